//! `flexjoint layout`: the Foxglove layout for a config's joints (Foxglove: Layouts → Import from
//! file), labelled with their names (an arm's URDF names; `flexjoint_logger::layout`). The
//! presets' layouts in `foxglove/` are its output.

use super::common_args::ScenarioArgs;
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `flexjoint layout`.
#[derive(Debug, Args)]
pub struct LayoutArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Write the layout to FILE instead of standard output.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// Run it.
pub fn run(a: LayoutArgs) -> Result<ExitCode> {
    let cfg = a.scenario.load_stack()?;
    let names = flexjoint_sim::setup::joint_names(&cfg)?;
    // An arm's 3D panel follows its URDF's root link.
    let root = match cfg.arm.is_some() {
        true => Some(flexjoint_sim::setup::load_arm(&cfg)?.0.root_link().to_owned()),
        false => None,
    };
    let text = serde_json::to_string_pretty(&flexjoint_logger::layout::layout(&names, root.as_deref()))? + "\n";
    match &a.out {
        Some(p) => std::fs::write(p, &text).with_context(|| format!("cannot write {}", p.display()))?,
        None => out!("{text}"),
    }
    Ok(ExitCode::SUCCESS)
}
