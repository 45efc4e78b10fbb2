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
    if cfg.arm.is_some() {
        return run_arm(&cfg, &a);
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

/// What `simulate --json` prints for an arm: one JSON object on one line, metrics per joint.
#[derive(Debug, Serialize)]
struct ArmSimulateSummary<'a> {
    arm_scenario: &'static str,
    mode: ControlMode,
    /// Simulated time [s].
    duration_s: f64,
    /// Joint names of the URDF, chain order.
    joints: &'a [String],
    /// Nominal link inertias of the DOBs [kg m^2] (empty in `free`).
    nominal_link_inertias_kgm2: &'a [f64],
    /// Per joint, over 0.5 s <= t < end.
    metrics: &'a [flexjoint_sim::arm::ArmJointMetrics],
    /// Total energy at the first and the last sample [J].
    energy_first_j: Option<f64>,
    energy_last_j: Option<f64>,
    safety_stop: Option<&'a str>,
    wall_s: f64,
}

/// The arm (`[arm]` in the config): N joints, columns per joint.
fn run_arm(cfg: &flexjoint_common::config::Config, a: &SimulateArgs) -> Result<ExitCode> {
    let t0 = Instant::now();
    let result = flexjoint_sim::arm::simulate_arm(cfg)?;
    let wall_s = t0.elapsed().as_secs_f64();
    let tr = &result.trace;
    if let Some(path) = &a.csv {
        use anyhow::Context;
        let mut w = csv::Writer::from_writer(Vec::new());
        w.write_record(tr.csv_header())?;
        for k in 0..tr.len() {
            w.write_record(tr.csv_row(k).iter().map(|v| v.to_string()))?;
        }
        let bytes = w.into_inner().map_err(|e| e.into_error())?;
        super::write_atomic(path, &bytes).with_context(|| format!("cannot write {}", path.display()))?;
    }
    let sim_s = tr.len() as f64 * cfg.timing.period_s;
    if a.json {
        let summary = ArmSimulateSummary {
            arm_scenario: result.scenario.as_str(),
            mode: result.mode,
            duration_s: sim_s,
            joints: &result.joint_names,
            nominal_link_inertias_kgm2: &result.nominal_link_inertias_kgm2,
            metrics: &result.metrics,
            energy_first_j: tr.energy_j.first().copied(),
            energy_last_j: tr.energy_j.last().copied(),
            safety_stop: result.safety_stop.as_deref(),
            wall_s,
        };
        outln!("{}", serde_json::to_string(&summary)?);
    } else {
        outln!(
            "simulate: arm of {} joints, {} / {}, {:.3} s simulated in {:.3} s ({:.0}x real time)",
            tr.n,
            result.scenario.as_str(),
            result.mode,
            sim_s,
            wall_s,
            sim_s / wall_s.max(1e-9)
        );
        outln!("metrics over 0.5 s <= t < end, per joint [Nm, rad/s]:");
        outln!("  joint  rms_e      max_abs_e  rms_coupl  max_coupl  rms_tau_m  max_tau_m  max_abs_dq");
        for m in &result.metrics {
            outln!(
                "  {:<5}  {:<9.5}  {:<9.5}  {:<9.5}  {:<9.5}  {:<9.5}  {:<9.5}  {:.5}",
                m.joint,
                m.rms_e,
                m.max_abs_e,
                m.rms_coupling,
                m.max_abs_coupling,
                m.rms_tau_m,
                m.max_abs_tau_m,
                m.max_abs_dq
            );
        }
        if let Some(s) = &result.safety_stop {
            outln!("SAFETY STOP: {s}");
        }
    }
    Ok(if result.safety_stop.is_some() { ExitCode::from(1) } else { ExitCode::SUCCESS })
}
