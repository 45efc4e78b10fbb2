//! `flexjoint layout`: the Foxglove layout for a config's stack (Foxglove: Layouts → Import from
//! file). One joint: the hand-made `foxglove/flexjoint.json`; an arm: one made for its N joints,
//! labelled with the URDF's joint names (`flexjoint_logger::layout`).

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
    let text = if cfg.arm.is_some() {
        let (model, _) = flexjoint_sim::arm::load_arm(&cfg)?;
        let names: Vec<String> = model.joints().iter().map(|j| j.name.clone()).collect();
        serde_json::to_string_pretty(&flexjoint_logger::layout::arm_layout(&names))? + "\n"
    } else {
        flexjoint_logger::layout::JOINT_LAYOUT.to_owned()
    };
    match &a.out {
        Some(p) => std::fs::write(p, &text).with_context(|| format!("cannot write {}", p.display()))?,
        None => out!("{text}"),
    }
    Ok(ExitCode::SUCCESS)
}
