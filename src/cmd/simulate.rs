//! `flexjoint simulate`: the in-process lockstep run.

use super::common_args::ScenarioArgs;
use anyhow::{Context, Result};
use clap::Args;
use flexjoint_common::metrics::TrackingMetrics;
use flexjoint_sim::{SimRow, simulate};
use std::io::{BufWriter, Write};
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
        write_csv(path, &result.rows).with_context(|| format!("cannot write {}", path.display()))?;
    }
    let sim_s = result.rows.len() as f64 * cfg.timing.period_s;
    if a.json {
        let m = &result.metrics;
        let opt = |v: Option<f64>| v.map_or("null".to_owned(), |x| format!("{x:?}"));
        outln!(
            "{{\"scenario\":\"{}\",\"mode\":\"{}\",\"duration_s\":{:?},\"samples\":{},\"rms_e\":{},\"max_abs_e\":{},\"ss_err\":{},\"tone_amp\":{},\"rms_tau_m\":{},\"max_abs_tau_m\":{},\"safety_stop\":{},\"wall_s\":{:?}}}",
            cfg.scenario.reference.as_str(),
            cfg.controller.mode,
            sim_s,
            m.samples,
            opt(m.rms_e),
            opt(m.max_abs_e),
            opt(m.ss_err),
            opt(m.tone_amp),
            opt(m.rms_tau_m),
            opt(m.max_abs_tau_m),
            result.safety_stop.as_ref().map_or("null".to_owned(), |s| format!("{s:?}")),
            wall_s
        );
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

fn write_csv(path: &PathBuf, rows: &[SimRow]) -> std::io::Result<()> {
    let mut w = BufWriter::new(std::fs::File::create(path)?);
    writeln!(w, "{}", SimRow::CSV_HEADER)?;
    for r in rows {
        writeln!(w, "{}", r.csv_line())?;
    }
    w.flush()
}
