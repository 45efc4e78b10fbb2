//! The process roles. Filled in by the real-time processes, logger and launch work (issues 4-6).

use anyhow::{Result, bail};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of a process role.
#[derive(Debug, Args)]
pub struct RoleArgs {
    /// TOML config file (defaults: the paper's Table 1).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// A role that is not built yet says so and fails; it never pretends to run.
pub fn not_yet(role: &str, _args: RoleArgs) -> Result<ExitCode> {
    bail!(
        "`flexjoint {role}` is not implemented yet; `flexjoint simulate` runs plant and controller in one process"
    )
}
