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
    /// The Zenoh user this process presents when it connects (Zenoh's user/password
    /// authentication); "" = none. Needs `password_file`.
    pub user: String,
    /// A file holding `user`'s password (one line; owner-only, relative to this config file). The
    /// password itself never goes into the config, which every run records. "" = none.
    pub password_file: String,
    /// Zenoh's user/password dictionary (`user:password` per line; owner-only, relative to this
    /// config file): a process that *listens* accepts only peers that present a user and password
    /// in it, and the bridge then enforces Zenoh access control (docs/REMOTE.md). "" = anyone.
    pub users_file: String,
    /// The users (of `users_file`) whose `bridge/param` queries the bridge accepts when remote
    /// tuning is on (`--remote-tuning`, which needs this list): Zenoh's access control refuses
    /// everyone else's.
    pub tuning_users: Vec<String>,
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
            user: String::new(),
            password_file: String::new(),
            users_file: String::new(),
            tuning_users: Vec::new(),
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
        if self.user.is_empty() != self.password_file.is_empty() {
            let (key, value) = if self.user.is_empty() {
                ("zenoh.user", "\"\"".to_owned())
            } else {
                ("zenoh.password_file", "\"\"".to_owned())
            };
            return Err(invalid(key, value, "zenoh.user and zenoh.password_file are set together (or neither)"));
        }
        if !self.user.is_empty() && !is_zenoh_user(&self.user) {
            return Err(invalid("zenoh.user", format!("{:?}", self.user), USER_NAMES));
        }
        for u in &self.tuning_users {
            if !is_zenoh_user(u) {
                return Err(invalid("zenoh.tuning_users", format!("{u:?}"), USER_NAMES));
            }
        }
        if !self.tuning_users.is_empty() && self.users_file.is_empty() {
            return Err(invalid(
                "zenoh.tuning_users",
                format!("{:?}", self.tuning_users),
                "a list only with zenoh.users_file set: tuning users are authenticated users",
            ));
        }
        Ok(())
    }

    /// Why remote tuning (`--remote-tuning`) cannot be on with this section, if it cannot: a
    /// change that moves the motors is taken only from an authenticated, named user, so it needs
    /// `users_file` (who may connect) and `tuning_users` (who of them may tune).
    pub fn remote_tuning_refusal(&self) -> Option<String> {
        if self.authenticates_peers() && !self.tuning_users.is_empty() {
            return None;
        }
        Some(
            "--remote-tuning needs Zenoh authentication: set zenoh.users_file (the users who may connect) and \
             zenoh.tuning_users (those of them who may tune) in the config (docs/REMOTE.md); without them no \
             remote change is taken"
                .to_owned(),
        )
    }

    /// Whether this process authenticates the peers that connect to it (`users_file` set).
    pub fn authenticates_peers(&self) -> bool {
        !self.users_file.is_empty()
    }

    /// The files of this section that hold secrets, with their keys: each must be a regular file
    /// only its owner can read or write (`Config::check_host`).
    pub fn secret_files(&self) -> Vec<(&'static str, &str)> {
        [("zenoh.password_file", self.password_file.as_str()), ("zenoh.users_file", self.users_file.as_str())]
            .into_iter()
            .filter(|(_, f)| !f.is_empty())
            .collect()
    }
}

/// What a Zenoh user name may be here: it goes into Zenoh's dictionary (`user:password`) and into
/// its access-control subjects, so no ':' and no white space.
const USER_NAMES: &str = "1 to 64 characters of A-Z a-z 0-9 _ - . @";

fn is_zenoh_user(u: &str) -> bool {
    (1..=64).contains(&u.len()) && u.chars().all(|c| c.is_ascii_alphanumeric() || "_-.@".contains(c))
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
