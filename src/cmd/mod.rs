//! The subcommands. Each module parses its arguments and calls the libraries; no physics,
//! control or IPC logic lives here.

pub mod analyze;
pub mod bench;
pub mod bode;
pub mod common_args;
pub mod config;
pub mod inject;
pub mod launch;
pub mod launch_report;
pub mod param;
pub mod report;
pub mod reproduce;
pub mod roles;
pub mod simulate;

/// A command-line value that is wrong in a way clap cannot see (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);
