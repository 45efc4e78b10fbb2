//! `flexjoint bench`: latency measurements against the machine's own floor.
//! Only `floor` exists so far; `loop`, `compare` and `ipc` are issue 8's remaining work.

use super::common_args::ScenarioArgs;
use anyhow::Result;
use clap::{Args, Subcommand};
use flexjoint_common::signals;
use flexjoint_common::timing::{Percentiles, hgrm, percentile_table};
use flexjoint_controller::floor::run_floor;
use std::path::PathBuf;
use std::process::ExitCode;

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// The OS floor: the controller's thread settings and absolute-deadline loop with an empty
    /// cycle on the controller's CPU (a cyclictest equivalent). Prints the wake-up latency table.
    Floor(FloorArgs),
}

/// Arguments of `flexjoint bench floor`.
#[derive(Debug, Args)]
pub struct FloorArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Seconds to run.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Also write wake_latency_floor.hgrm and period_floor.hgrm to DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

/// Run it.
pub fn run(c: BenchCommand) -> Result<ExitCode> {
    match c {
        BenchCommand::Floor(a) => {
            let cfg = a.scenario.load()?;
            if !(a.seconds > 0.0 && a.seconds <= 86_400.0) {
                return Err(super::UsageError(format!("--seconds must be in (0, 86400], not {}", a.seconds)).into());
            }
            signals::install_termination_handler();
            let f = run_floor(&cfg, a.seconds);
            for r in &f.rt.refusals {
                eprintln!("bench floor: WARNING: {r}; this is not the real-time floor");
            }
            if let Some(dir) = &a.out {
                std::fs::create_dir_all(dir)?;
                std::fs::write(dir.join("wake_latency_floor.hgrm"), hgrm(&f.wake_latency))?;
                std::fs::write(dir.join("period_floor.hgrm"), hgrm(&f.period))?;
            }
            if a.json {
                let v = serde_json::json!({
                    "cycles": f.cycles,
                    "missed_periods": f.missed_periods,
                    "wake_latency": Percentiles::of(&f.wake_latency),
                    "period": Percentiles::of(&f.period),
                    "rt": f.rt.to_string(),
                    "rt_refusals": f.rt.refusals,
                });
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                print!("{}", percentile_table(&[("wake-up latency", &f.wake_latency), ("period", &f.period)]));
                println!("floor: {} cycles, {} missed periods; {}", f.cycles, f.missed_periods, f.rt);
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
