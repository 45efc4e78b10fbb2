//! `--zenoh-listen` / `--zenoh-connect` of `launch`, `bridge` and `logger`: one definition, so the
//! three accept the same endpoints and say the same about them.

use clap::Args;
use flexjoint_common::config::{Config, check_zenoh_endpoint};
use flexjoint_remote::Endpoints;

/// Where a Zenoh session listens and what it connects to (overriding `[zenoh]` of the config).
#[derive(Debug, Clone, Default, Args)]
pub struct ZenohArgs {
    /// Listen for Zenoh peers on ENDPOINT, e.g. tcp/0.0.0.0:7447 (repeatable; replaces the
    /// config's zenoh.listen/zenoh.connect). This build has Zenoh's TCP transport only.
    #[arg(long, value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub zenoh_listen: Vec<String>,
    /// Connect to a Zenoh peer or router at ENDPOINT, e.g. tcp/robot:7447 (repeatable; replaces
    /// the config's zenoh.listen/zenoh.connect). Retried in the background until it answers.
    #[arg(long, value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub zenoh_connect: Vec<String>,
}

impl ZenohArgs {
    /// Whether the command line asked for Zenoh.
    pub fn given(&self) -> bool {
        !self.zenoh_listen.is_empty() || !self.zenoh_connect.is_empty()
    }

    /// The endpoints to use: the command line's, else the config's.
    pub fn endpoints(&self, cfg: &Config) -> Endpoints {
        Endpoints::resolve(&cfg.zenoh, &self.zenoh_listen, &self.zenoh_connect)
    }

    /// The same options, for a child process.
    pub fn to_args(&self) -> Vec<String> {
        let listen = self.zenoh_listen.iter().flat_map(|e| ["--zenoh-listen".to_owned(), e.clone()]);
        let connect = self.zenoh_connect.iter().flat_map(|e| ["--zenoh-connect".to_owned(), e.clone()]);
        listen.chain(connect).collect()
    }
}

fn parse_endpoint(s: &str) -> Result<String, String> {
    check_zenoh_endpoint("--zenoh-listen/--zenoh-connect", s).map_err(|e| e.to_string())?;
    Ok(s.to_owned())
}
