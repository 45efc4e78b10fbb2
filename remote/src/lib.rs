//! A running stack beyond its machine, over Eclipse Zenoh (docs/REMOTE.md).
//!
//! iceoryx2 ends at the machine's edge. The bridge process (`flexjoint bridge`) republishes every
//! recorded topic on Zenoh, and the remote logger (`flexjoint logger --zenoh-connect`) writes them
//! to an MCAP file on another host. Everything past one machine — peers, routers such as
//! `zenohd`, many subscribers — is Zenoh's job, not ours. This crate holds what both ends must
//! agree on, in one place:
//! - [`keys`]: the key expressions (`flexjoint/<instance>/<topic>`, the bridge's own keys);
//! - [`wire`]: what travels under them — each message's bytes exactly as the MCAP file holds them
//!   (CDR behind a `std_msgs/Header`, or `foxglove.Log` protobuf), its sequence number and stamps in
//!   a fixed 33-byte attachment ([`wire::SampleMeta`]), the run's description for late joiners
//!   ([`wire::RunInfo`]), the end of the run ([`wire::RunEnd`]), and remote parameter changes;
//! - [`security`]: Zenoh's authentication and access control, from `[zenoh]`;
//! - [`open`]: a Zenoh session from the `[zenoh]` config section and the command line.
//!
//! Nothing here touches iceoryx2 or a real-time thread: only the bridge and the logger link it.

#![warn(missing_docs)]

pub mod keys;
pub mod security;
pub mod wire;

use flexjoint_common::config::{ZenohMode, ZenohParams};
use zenoh::Wait;

pub use zenoh;

/// A Zenoh session could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    /// The Zenoh config file could not be read or is invalid.
    #[error("cannot use the Zenoh config file {path}: {message}")]
    ConfigFile {
        /// The file.
        path: String,
        /// Zenoh's message.
        message: String,
    },
    /// A setting was refused by Zenoh.
    #[error("Zenoh refused the setting {key} = {value}: {message}")]
    Setting {
        /// Zenoh's config key.
        key: &'static str,
        /// The value.
        value: String,
        /// Zenoh's message.
        message: String,
    },
    /// A file holding a secret (password, user dictionary) is unsafe or malformed.
    #[error("{key}: {message}")]
    Secret {
        /// The config key that names the file.
        key: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The session did not open (an endpoint to listen on is in use, ...).
    #[error("cannot open a Zenoh session ({endpoints}): {message}")]
    Open {
        /// Which endpoints it was given.
        endpoints: String,
        /// Zenoh's message.
        message: String,
    },
    /// Declaring a publisher, subscriber, queryable or token failed.
    #[error("Zenoh {what} on {key}: {message}")]
    Declare {
        /// What was declared.
        what: &'static str,
        /// Its key expression.
        key: String,
        /// Zenoh's message.
        message: String,
    },
}

/// Where a session listens and what it connects to.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Endpoints {
    /// Endpoints to listen on (`tcp/0.0.0.0:7447`).
    pub listen: Vec<String>,
    /// Endpoints to connect to (`tcp/robot:7447`, a router).
    pub connect: Vec<String>,
}

impl Endpoints {
    /// The command line's endpoints if it gave any, else the config's.
    pub fn resolve(p: &ZenohParams, listen: &[String], connect: &[String]) -> Self {
        if listen.is_empty() && connect.is_empty() {
            Self { listen: p.listen.clone(), connect: p.connect.clone() }
        } else {
            Self { listen: listen.to_vec(), connect: connect.to_vec() }
        }
    }

    /// Whether there is anything to listen on or connect to.
    pub fn is_empty(&self) -> bool {
        self.listen.is_empty() && self.connect.is_empty()
    }
}

impl std::fmt::Display for Endpoints {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut parts = Vec::new();
        if !self.listen.is_empty() {
            parts.push(format!("listen {}", self.listen.join(", ")));
        }
        if !self.connect.is_empty() {
            parts.push(format!("connect {}", self.connect.join(", ")));
        }
        if parts.is_empty() {
            parts.push("no endpoints".to_owned());
        }
        f.write_str(&parts.join("; "))
    }
}

/// The Zenoh config of a session: the config file's (if any), then our settings on top —
/// mode, multicast scouting off (nothing connects unless told where), the endpoints, and the
/// authentication and access control of [`security`] for `role`.
///
/// A peer retries its `connect` endpoints in the background (Zenoh's default for peers), so one
/// started before the other side, or whose link dropped, connects when the other side is there.
pub fn zenoh_config(p: &ZenohParams, at: &Endpoints, role: security::Role<'_>) -> Result<zenoh::Config, RemoteError> {
    let mut c = if p.config_file.is_empty() {
        zenoh::Config::default()
    } else {
        // Zenoh reads the file itself: hand it only a regular file within the bound.
        flexjoint_files::read_bounded(std::path::Path::new(&p.config_file), flexjoint_files::MAX_CONFIG_BYTES)
            .map_err(|e| RemoteError::ConfigFile { path: p.config_file.clone(), message: e.to_string() })?;
        zenoh::Config::from_file(&p.config_file)
            .map_err(|e| RemoteError::ConfigFile { path: p.config_file.clone(), message: e.to_string() })?
    };
    let json = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
    let mode = match p.mode {
        ZenohMode::Peer => "\"peer\"",
        ZenohMode::Client => "\"client\"",
    };
    let settings: [(&'static str, String); 4] = [
        ("mode", mode.to_owned()),
        ("scouting/multicast/enabled", "false".to_owned()),
        ("listen/endpoints", json(&at.listen)),
        ("connect/endpoints", json(&at.connect)),
    ];
    for (key, value) in settings {
        if (key == "listen/endpoints" && at.listen.is_empty()) || (key == "connect/endpoints" && at.connect.is_empty())
        {
            continue;
        }
        c.insert_json5(key, &value).map_err(|e| RemoteError::Setting { key, value, message: e.to_string() })?;
    }
    security::apply(&mut c, p, role)?;
    Ok(c)
}

/// Open a session (see [`zenoh_config`]).
pub fn open(p: &ZenohParams, at: &Endpoints, role: security::Role<'_>) -> Result<zenoh::Session, RemoteError> {
    let c = zenoh_config(p, at, role)?;
    zenoh::open(c).wait().map_err(|e| RemoteError::Open { endpoints: at.to_string(), message: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_line_endpoints_replace_the_configs() {
        let p = ZenohParams { listen: vec!["tcp/0.0.0.0:7447".into()], ..Default::default() };
        assert_eq!(Endpoints::resolve(&p, &[], &[]).listen, p.listen);
        let cli = Endpoints::resolve(&p, &[], &["tcp/127.0.0.1:9".into()]);
        assert_eq!(cli, Endpoints { listen: vec![], connect: vec!["tcp/127.0.0.1:9".into()] });
        assert_eq!(cli.to_string(), "connect tcp/127.0.0.1:9");
    }

    #[test]
    fn our_settings_go_on_top_of_a_zenoh_config_file() {
        let d = std::env::temp_dir().join(format!("fj-zcfg-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let f = d.join("z.json5");
        std::fs::write(&f, "{ mode: \"client\", scouting: { multicast: { enabled: true } }, transport: { link: { tx: { lease: 3000 } } } }").unwrap();
        let p = ZenohParams { config_file: f.display().to_string(), ..Default::default() };
        let c = zenoh_config(
            &p,
            &Endpoints { listen: vec!["tcp/127.0.0.1:0".into()], connect: vec![] },
            security::Role::Client,
        )
        .unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"peer\"");
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(c.get_json("transport/link/tx/lease").unwrap(), "3000", "the file's other settings stay");
        assert!(c.get_json("listen/endpoints").unwrap().contains("tcp/127.0.0.1:0"));
        std::fs::write(&f, "{ mode: ").unwrap();
        let e = zenoh_config(&p, &Endpoints::default(), security::Role::Client).unwrap_err().to_string();
        assert!(e.contains("z.json5"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
