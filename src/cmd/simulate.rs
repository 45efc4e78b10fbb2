//! `flexjoint simulate`: the in-process lockstep run, for any number of joints.

use super::common_args::ScenarioArgs;
use anyhow::{Context, Result};
use clap::Args;
use flexjoint_common::config::ControlMode;
use flexjoint_common::metrics::TrackingMetrics;
use flexjoint_sim::{JointMetrics, simulate};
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
    /// Write one row per control sample to FILE: t_s, then for each joint tau_d, tau_d', tau,
    /// tau', e, u, d_hat, tau_m, q, theta_m/n, rho_m, q', theta_m, theta_m', d (what the DOB
    /// estimates), coupling. The paper's joint's columns are named `tau_nm`, ...; an arm's carry
    /// the joint's number, `tau2_nm`.
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// Print the metrics as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// What `simulate --json` prints: one JSON object on one line.
#[derive(Debug, Serialize)]
struct SimulateSummary<'a> {
    /// The scenario: the paper's reference (`step`, `tracking`), an arm's (`gravity-comp`, `free`).
    scenario: &'a str,
    mode: ControlMode,
    /// Simulated time [s].
    duration_s: f64,
    /// The joints' names (`joint` for the paper's joint; an arm's URDF names).
    joints: &'a [String],
    /// `samples`, `rms_e`, ... of the joint the summaries follow (the paper's joint, an arm's
    /// stepped joint or joint 1), at the top level (null where a metric does not apply).
    #[serde(flatten)]
    metrics: &'a TrackingMetrics,
    /// Every joint's metrics, over 0.5 s <= t < end.
    joint_metrics: &'a [JointMetrics],
    /// Nominal link inertias of an arm's DOBs [kg m^2].
    #[serde(skip_serializing_if = "<[f64]>::is_empty")]
    nominal_link_inertias_kgm2: &'a [f64],
    /// Total energy at the first and the last sample [J].
    energy_first_j: Option<f64>,
    energy_last_j: Option<f64>,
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
    // An offline study moves no joint: gains the stack would refuse are simulated, said loudly.
    if let Err(e) = flexjoint_sim::analysis::check_config_stability(&cfg) {
        errln!("flexjoint: WARNING: {e}: launch and the controller refuse these gains; simulated anyway");
    }
    let t0 = Instant::now();
    let result = simulate(&cfg)?;
    let wall_s = t0.elapsed().as_secs_f64();
    let tr = &result.trace;
    if let Some(path) = &a.csv {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.write_record(tr.csv_header())?;
        for k in 0..tr.len() {
            w.serialize(tr.csv_row(k))?;
        }
        let bytes = w.into_inner().map_err(|e| e.into_error())?;
        super::write_atomic(path, &bytes).with_context(|| format!("cannot write {}", path.display()))?;
    }
    let sim_s = tr.len() as f64 * cfg.timing.period_s;
    if a.json {
        let summary = SimulateSummary {
            scenario: result.scenario,
            mode: cfg.controller.mode,
            duration_s: sim_s,
            joints: &result.joint_names,
            metrics: &result.metrics,
            joint_metrics: &result.joint_metrics,
            nominal_link_inertias_kgm2: &result.nominal_link_inertias_kgm2,
            energy_first_j: tr.energy_j.first().copied(),
            energy_last_j: tr.energy_j.last().copied(),
            safety_stop: result.safety_stop.as_deref(),
            wall_s,
        };
        outln!("{}", serde_json::to_string(&summary)?);
    } else {
        let joints = if tr.n == 1 { String::new() } else { format!("{} joints, ", tr.n) };
        let what = format!("{joints}{} / {}", result.scenario, cfg.controller.mode);
        outln!(
            "simulate: {what}, {sim_s:.3} s simulated in {wall_s:.3} s ({:.0}x real time)",
            sim_s / wall_s.max(1e-9)
        );
        if tr.n == 1 {
            print_metrics(&result.metrics);
        } else {
            print_joint_metrics(&result.joint_metrics);
        }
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

fn print_joint_metrics(joints: &[JointMetrics]) {
    let f = |v: Option<f64>| v.map_or("-".to_owned(), |x| format!("{x:.5}"));
    outln!("metrics over 0.5 s <= t < end, per joint [Nm, rad/s]:");
    outln!("  joint  rms_e      max_abs_e  rms_coupl  max_coupl  rms_tau_m  max_tau_m  max_abs_dq");
    for m in joints {
        let t = &m.tracking;
        outln!(
            "  {:<5}  {:<9}  {:<9}  {:<9.5}  {:<9.5}  {:<9}  {:<9}  {:.5}",
            m.joint,
            f(t.rms_e),
            f(t.max_abs_e),
            m.rms_coupling,
            m.max_abs_coupling,
            f(t.rms_tau_m),
            f(t.max_abs_tau_m),
            m.max_abs_dq
        );
    }
}
