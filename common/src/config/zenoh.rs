//! `[zenoh]`: the Zenoh bridge and the remote logger, beyond one machine (docs/REMOTE.md).
//!
//! Why a section of its own: only `flexjoint bridge` and a remote logger read it; the endpoints
//! and topics are checked at load, as this build can use them (TCP only, our channel names), so a
//! typo is refused before anything starts.

use super::ConfigError;
use super::check::invalid;
use serde::{Deserialize, Serialize};

/// Zenoh's role for a process of ours: a peer (talks to peers and routers directly) or a client
/// (talks through one router, e.g. `zenohd`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// Zenoh peer.
    #[default]
    Peer,
    /// Zenoh client of a router.
    Client,
}

impl ZenohMode {
    /// The name Zenoh's own config uses.
    pub fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
        }
    }
}

/// The Zenoh bridge (`flexjoint bridge`) and the remote logger (`flexjoint logger --zenoh-connect`).
///
/// The endpoints here are used when no `--zenoh-listen`/`--zenoh-connect` is given on the command
/// line; Zenoh's multicast scouting is off, so nothing connects unless told where.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohParams {
    /// "peer" or "client".
    pub mode: ZenohMode,
    /// Endpoints to listen on, e.g. `["tcp/0.0.0.0:7447"]` (this build: TCP only).
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `["tcp/robot:7447"]` or a router's.
    pub connect: Vec<String>,
    /// MCAP channel names to bridge (e.g. `["/joint/sensor", "/log"]`); empty: every channel.
    pub topics: Vec<String>,
    /// Optional Zenoh JSON5 config file (relative to this config file), read first; `mode` and the
    /// endpoints above (or the command line's) are then set on top of it. "" = none.
    pub config_file: String,
    /// Messages the bridge holds for the network before it drops (and counts) new ones: what a
    /// stalled or vanished remote side can cost, never the control loop.
    pub queue_messages: usize,
}

impl Default for ZenohParams {
    fn default() -> Self {
        Self {
            mode: ZenohMode::Peer,
            listen: Vec::new(),
            connect: Vec::new(),
            topics: Vec::new(),
            config_file: String::new(),
            // Two seconds of every 1 kHz topic.
            queue_messages: 8192,
        }
    }
}

impl ZenohParams {
    /// The topics to bridge (every one when `topics` is empty; the names were validated).
    pub fn bridged_topics(&self) -> Vec<crate::topics::Topic> {
        let all = crate::topics::Topic::ALL.into_iter();
        if self.topics.is_empty() {
            return all.collect();
        }
        all.filter(|t| self.topics.iter().any(|n| n == t.channel())).collect()
    }

    /// Every value of `[zenoh]` that holds on any machine: TCP endpoints, our channel names, a
    /// queue of 16 ..= 1 048 576 messages. Whether `config_file` exists is
    /// `Config::check_host`'s question.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        for e in &self.listen {
            check_zenoh_endpoint("zenoh.listen", e)?;
        }
        for e in &self.connect {
            check_zenoh_endpoint("zenoh.connect", e)?;
        }
        for t in &self.topics {
            if crate::topics::Topic::from_channel(t).is_none() {
                let names: Vec<&str> = crate::topics::Topic::ALL.iter().map(|t| t.channel()).collect();
                return Err(invalid("zenoh.topics", format!("{t:?}"), &format!("channel names: {}", names.join(", "))));
            }
        }
        if !(16..=1_048_576).contains(&self.queue_messages) {
            return Err(invalid("zenoh.queue_messages", self.queue_messages, "16 ..= 1048576"));
        }
        Ok(())
    }
}

/// Check a Zenoh endpoint as this build can use it: `tcp/<host>:<port>` (only Zenoh's TCP transport
/// is compiled in), host a name, an IPv4 address or a bracketed IPv6 address.
pub fn check_zenoh_endpoint(key: &'static str, endpoint: &str) -> Result<(), ConfigError> {
    let allowed =
        "tcp/<host>:<port>, e.g. tcp/0.0.0.0:7447 or tcp/[::1]:7447 (this build has Zenoh's TCP transport only)";
    let bad = || invalid(key, format!("{endpoint:?}"), allowed);
    let addr = endpoint.strip_prefix("tcp/").ok_or_else(bad)?;
    let (host, port) = addr.rsplit_once(':').ok_or_else(bad)?;
    let host_ok = if let Some(v6) = host.strip_prefix('[').and_then(|h| h.strip_suffix(']')) {
        v6.parse::<std::net::Ipv6Addr>().is_ok()
    } else {
        !host.is_empty() && host.chars().all(|c| c.is_ascii_alphanumeric() || c == '.' || c == '-')
    };
    if !host_ok || port.parse::<u16>().is_err() {
        return Err(bad());
    }
    Ok(())
}
