//! `flexjoint simulate`: the in-process lockstep run.

use super::common_args::ScenarioArgs;
use anyhow::Result;
use clap::Args;
use flexjoint_common::config::{ControlMode, Reference};
use flexjoint_common::metrics::TrackingMetrics;
use flexjoint_sim::simulate;
use serde::Serialize;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Arguments of `flexjoint simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Extra delay of each command [s] (0 ..= 10 periods); overrides `scenario.command_delay_s`.
    #[arg(long, value_name = "S", allow_hyphen_values = true)]
    delay: Option<f64>,
    /// Write one row per control sample to FILE (t, tau_d, tau_d', tau, tau', e, u, d_hat, tau_m,
    /// q, theta_m/n, rho_m).
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// Print the metrics as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// What `simulate --json` prints: one JSON object on one line.
#[derive(Debug, Serialize)]
struct SimulateSummary<'a> {
    scenario: Reference,
    mode: ControlMode,
    /// Simulated time [s].
    duration_s: f64,
    /// `samples`, `rms_e`, ... at the top level (null where a metric does not apply).
    #[serde(flatten)]
    metrics: &'a TrackingMetrics,
    /// Why the plant stopped itself, or null.
    safety_stop: Option<&'a str>,
    /// Wall-clock time of the run [s].
    wall_s: f64,
}

/// Run it.
pub fn run(a: SimulateArgs) -> Result<ExitCode> {
    let mut cfg = a.scenario.load()?;
    if let Some(d) = a.delay {
        cfg.scenario.command_delay_s = d;
        cfg.validate()?;
    }
    let t0 = Instant::now();
    let result = simulate(&cfg);
    let wall_s = t0.elapsed().as_secs_f64();
    if let Some(path) = &a.csv {
        super::write_csv(path, &result.rows)?;
    }
    let sim_s = result.rows.len() as f64 * cfg.timing.period_s;
    if a.json {
        let summary = SimulateSummary {
            scenario: cfg.scenario.reference,
            mode: cfg.controller.mode,
            duration_s: sim_s,
            metrics: &result.metrics,
            safety_stop: result.safety_stop.as_deref(),
            wall_s,
        };
        outln!("{}", serde_json::to_string(&summary)?);
    } else {
        outln!(
            "simulate: {} / {}, {:.3} s simulated in {:.3} s ({:.0}x real time)",
            cfg.scenario.reference.as_str(),
            cfg.controller.mode,
            sim_s,
            wall_s,
            sim_s / wall_s.max(1e-9)
        );
        print_metrics(&result.metrics);
        if let Some(s) = &result.safety_stop {
            outln!("SAFETY STOP: {s}");
        }
    }
    Ok(if result.safety_stop.is_some() { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

fn print_metrics(m: &TrackingMetrics) {
    let f = |v: Option<f64>| v.map_or("-".to_owned(), |x| format!("{x:.6}"));
    outln!("metrics over 0.5 s <= t < end ({} samples):", m.samples);
    outln!("  rms_e          {} Nm", f(m.rms_e));
    outln!("  max_abs_e      {} Nm", f(m.max_abs_e));
    outln!("  ss_err         {} Nm (mean e over the last 1 s, step only)", f(m.ss_err));
    outln!("  tone_amp       {} Nm (disturbance frequency in e)", f(m.tone_amp));
    outln!("  rms_tau_m      {} Nm", f(m.rms_tau_m));
    outln!("  max_abs_tau_m  {} Nm", f(m.max_abs_tau_m));
}
