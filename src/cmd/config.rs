//! `flexjoint config show|check`.

use anyhow::Result;
use clap::Subcommand;
use flexjoint_common::config::Config;
use std::path::PathBuf;
use std::process::ExitCode;

/// Print or validate the config.
#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Print the effective config as TOML (the defaults, or FILE with defaults filled in).
    Show {
        /// TOML config file; without it, the defaults (the paper's Table 1).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Validate FILE: exit 0 if it is valid, 2 with a message naming the bad key otherwise.
    Check {
        /// TOML config file.
        file: PathBuf,
    },
}

/// Run it.
pub fn run(c: ConfigCommand) -> Result<ExitCode> {
    match c {
        ConfigCommand::Show { config } => {
            let cfg = Config::load(config.as_deref())?;
            out!("{}", cfg.to_toml_string());
        }
        ConfigCommand::Check { file } => {
            let cfg = Config::from_file(&file)?;
            super::common_args::warn_about(&cfg);
            // What the processes build (an arm against its URDF) and the gains' stability rule:
            // `config check` refuses what `launch` would.
            flexjoint_sim::setup::check(&cfg)?;
            super::common_args::check_gains(&cfg)?;
            outln!("{}: valid", file.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
