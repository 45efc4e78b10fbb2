//! `flexjoint report RUN`: what a recorded run contains, from its MCAP file alone.

use anyhow::Context;
use anyhow::Result;
use clap::Args;
use flexjoint_common::report::RunMode;
use flexjoint_common::verdict::{Evidence, Judgement, judge};
use flexjoint_logger::reader::{RunSummary, TraceRow, read_run, read_run_trace};
use flexjoint_plots::Figure;
use flexjoint_plots::figures::{
    RunTraces, ZOOM_S, disturbance_panel, latency_figure, motor_torque_panel, torque_panel, window,
};
use std::path::Path;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `flexjoint report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The run's MCAP file, or its run directory.
    run: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
    /// Also draw the run into DIR (created): tau_d_vs_tau.png, d_hat_vs_disturbance.png (each
    /// DOB's estimate against what it estimates, from the plant's truth), tau_m.png — a panel per
    /// joint for an arm, the whole run and its first second for one joint — and, for a real-time
    /// run, wake_latency.png (histogram and percentile spectrum).
    #[arg(long, value_name = "DIR")]
    plot: Option<PathBuf>,
}

/// Bin width of the wake-up latency histogram [us].
const LATENCY_BIN_US: f64 = 2.0;

/// Run it.
pub fn run(a: ReportArgs) -> Result<ExitCode> {
    let r = match &a.plot {
        None => read_run(&a.run)?,
        Some(dir) => {
            let (r, trace) = read_run_trace(&a.run)?;
            let written = plot(dir, &r.path, r.joints, &trace)?;
            errln!("report: wrote {}", written.join(", "));
            r
        }
    };
    let verdict = judge_file(&r)?;
    let recorded = r.metadata.get("verdict").and_then(|m| m.get("verdict")).cloned();
    if a.json {
        let mut v = serde_json::to_value(&r)?;
        v["verdict"] = serde_json::to_value(&verdict)?;
        v["recorded_verdict"] = serde_json::to_value(&recorded)?;
        super::write_stdout(&format!("{}\n", serde_json::to_string_pretty(&v)?))?;
        return Ok(ExitCode::SUCCESS);
    }
    let mut s = format!("== {}\n", r.path);
    for (topic, c) in &r.channels {
        s += &format!(
            "{topic:<20} {:>8} messages, {} lost, seq {}..{}{}\n",
            c.messages,
            c.gaps,
            c.first_seq.map_or("-".to_owned(), |v| v.to_string()),
            c.last_seq.map_or("-".to_owned(), |v| v.to_string()),
            if c.undecodable > 0 { format!(", {} undecodable", c.undecodable) } else { String::new() }
        );
    }
    let bad: u64 = r.channels.values().map(|c| c.undecodable).sum();
    if bad > 0 {
        s += &format!(
            "WARNING: {bad} message(s) do not decode as their channel's schema: left out of everything below{}\n",
            if bad as usize > r.undecodable.len() {
                format!(" (the first {} named)", r.undecodable.len())
            } else {
                String::new()
            }
        );
        for u in &r.undecodable {
            s += &format!(
                "  {} message {} (seq {}, log time {} ns): {}\n",
                u.topic, u.index, u.sequence, u.log_time_ns, u.detail
            );
        }
    }
    let m = &r.metrics;
    let f = |v: Option<f64>| v.map_or("-".to_owned(), |x| format!("{x:.4}"));
    if r.joints > 1 && !r.joint_metrics.is_empty() {
        s += &format!("tracking per joint over 0.5 s <= t < end ({} samples each):\n", m.samples);
        for (i, j) in r.joint_metrics.iter().enumerate() {
            s += &format!(
                "  joint {}: rms_e {} Nm, max_abs_e {} Nm, ss_err {} Nm, rms_tau_m {} Nm, max_abs_tau_m {} Nm\n",
                i + 1,
                f(j.rms_e),
                f(j.max_abs_e),
                f(j.ss_err),
                f(j.rms_tau_m),
                f(j.max_abs_tau_m)
            );
        }
    } else if r.joint_metrics.is_empty() {
        s += "tracking: none (scenario free: no control law)\n";
    } else {
        s += &format!(
            "tracking over 0.5 s <= t < end ({} samples): rms_e {} Nm, max_abs_e {} Nm, ss_err {} Nm, tone_amp {} Nm, rms_tau_m {} Nm, max_abs_tau_m {} Nm\n",
            m.samples,
            f(m.rms_e),
            f(m.max_abs_e),
            f(m.ss_err),
            f(m.tone_amp),
            f(m.rms_tau_m),
            f(m.max_abs_tau_m)
        );
    }
    if let Some(t) = &r.tip {
        s += &format!(
            "tip: |tip - reference| rms {:.3} mm, max {:.3} mm, at the end {:.3} mm ({} samples from 0.5 s); contact force max {:.3} N, at the end {:.3} N\n",
            t.rms_error_m * 1e3,
            t.max_error_m * 1e3,
            t.final_error_m * 1e3,
            t.samples,
            t.max_contact_force_n,
            t.final_contact_force_n
        );
    }
    if let Some(c) = &r.controller_report {
        if c.mode == RunMode::RealTime {
            s += &super::launch_report::timing_table(&c.timing, r.plant_report.as_ref().map(|p| &p.timing));
            if r.plant_report.is_none() {
                s += "loop delay: not in the file: no plant report (an external driver ran the joint: the loop delay is the driver's to measure)\n";
            }
        }
        s += &format!(
            "controller: {} cycles, missed periods {}, overruns {}; real-time settings: {}\n",
            c.timing.cycles, c.timing.missed_periods, c.timing.overruns, c.rt.rt
        );
    }
    if let Some(c) = r.controller_report.as_ref().filter(|c| c.mode == RunMode::RealTime) {
        let period_s = run_config(&r)?.timing.period_s;
        s += &super::launch_report::host_text(&c.host_cpu, Some(&c.worst_wake), Some(&c.longest_stall), period_s);
    }
    if let Some(m) = r.metadata.get(flexjoint_logger::replay_file::REPLAY_METADATA) {
        let get = |k: &str| m.get(k).map_or("?", |v| v.as_str());
        s += &format!(
            "replay of {} ({}): {} cycles replayed, first differing command at cycle {}; the replayed series: {} and {} (open loop: the plant did not answer them)\n",
            get("source"),
            get("changes"),
            get("cycles_replayed"),
            get("first_difference_cycle"),
            flexjoint_logger::replay_file::REPLAY_COMMAND,
            flexjoint_logger::replay_file::REPLAY_STATE
        );
    }
    if let Some(rt) = r.metadata.get("host") {
        s += &format!(
            "host: {} ({}), kernel {}\n",
            rt.get("hostname").map_or("?", |v| v),
            rt.get("cpu_model").map_or("?", |v| v),
            rt.get("kernel").map_or("?", |v| v)
        );
    }
    s += &format!("attachments: {}\n", r.attachments.join(", "));
    s += &super::launch_report::verdict_text(&verdict);
    match recorded {
        Some(v) if v != verdict.verdict.as_str() => {
            s += &format!(
                "  (the logger recorded {v}: it judged before the processes' last reports, or by older rules)\n"
            )
        }
        None => s += "  (recomputed: the file carries no verdict, recorded before verdicts existed)\n",
        Some(_) => {}
    }
    super::write_stdout(&s)?;
    Ok(ExitCode::SUCCESS)
}

/// The run's config, from its `run_config` metadata (the reader checked it is there).
fn run_config(r: &RunSummary) -> Result<flexjoint_common::config::Config> {
    let toml =
        r.metadata.get("run_config").and_then(|m| m.get("toml")).context("the file has no run_config metadata")?;
    Ok(flexjoint_common::config::Config::from_toml_str(toml, "run_config metadata")?)
}

/// The verdict of a recorded run from the file alone: the controller's and the plant's reports
/// attached to it, its sequence gaps and undecodable messages, and its own config's analysis and
/// simulation (docs/LAUNCH.md). A run recorded before the verdicts gets one from what its reports
/// hold (no stall or host figures: those rules see nothing).
fn judge_file(r: &RunSummary) -> Result<Judgement> {
    let cfg = run_config(r)?;
    let lost: Vec<(String, u64)> =
        r.channels.iter().filter(|(_, c)| c.gaps > 0).map(|(t, c)| (t.clone(), c.gaps)).collect();
    Ok(judge(&Evidence {
        mode: r.controller_report.as_ref().map(|c| c.mode),
        controller: r.controller_report.as_ref(),
        plant: r.plant_report.as_ref(),
        lost,
        undecodable: r.channels.values().map(|c| c.undecodable).sum(),
        ..flexjoint_sim::verdict::evidence(&cfg)
    }))
}

/// Draw a run's figures into `dir`, a panel per joint for an arm (the paper's joint: the whole
/// run and its first second); returns the files written.
fn plot(dir: &Path, name: &str, joints: usize, trace: &[TraceRow]) -> Result<Vec<String>> {
    anyhow::ensure!(
        !trace.is_empty(),
        "{name} holds no control samples to plot (an arm's scenario free runs no control law: plot /plant/truth in Foxglove)"
    );
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let n = joints.min(flexjoint_common::samples::MAX_JOINTS);
    let per_joint: Vec<RunTraces> = (0..n)
        .map(|i| {
            let mut r = RunTraces::default();
            for row in trace {
                let s = &row.state;
                r.push(row.t_s, s.tau_d_nm[i], s.tau_nm[i], s.d_hat_nm[i], row.d_nm[i], s.tau_m_nm[i]);
            }
            r
        })
        .collect();
    const TRUTH: &str = "what it estimates: d (plant truth)";
    let figures = if n == 1 {
        let r = &per_joint[0];
        let z = window(r, r.t_s[0], r.t_s[0] + ZOOM_S);
        let first = format!("first {ZOOM_S} s");
        [
            (
                "tau_d_vs_tau.png",
                Figure::new(
                    &format!("{name}: joint torque"),
                    vec![torque_panel("desired (dashed) and measured (solid)", r), torque_panel(&first, &z)],
                ),
            ),
            (
                "d_hat_vs_disturbance.png",
                Figure::new(
                    &format!("{name}: disturbance"),
                    vec![
                        disturbance_panel("d (dashed, from /plant/truth) and the DOB estimate d̂ (solid)", TRUTH, r),
                        disturbance_panel(&first, TRUTH, &z),
                    ],
                ),
            ),
            (
                "tau_m.png",
                Figure::new(
                    &format!("{name}: motor torque command"),
                    vec![motor_torque_panel("τm", r), motor_torque_panel(&first, &z)],
                ),
            ),
        ]
    } else {
        let label = |i: usize| format!("joint {}", i + 1);
        [
            (
                "tau_d_vs_tau.png",
                Figure::new(
                    &format!("{name}: joint torques, desired (dashed) and measured (solid)"),
                    per_joint.iter().enumerate().map(|(i, r)| torque_panel(&label(i), r)).collect(),
                ),
            ),
            (
                "d_hat_vs_disturbance.png",
                Figure::new(
                    &format!("{name}: DOB estimates d̂ (solid) and what each estimates, d (dashed, /plant/truth)"),
                    per_joint.iter().enumerate().map(|(i, r)| disturbance_panel(&label(i), TRUTH, r)).collect(),
                ),
            ),
            (
                "tau_m.png",
                Figure::new(
                    &format!("{name}: motor torque commands"),
                    per_joint.iter().enumerate().map(|(i, r)| motor_torque_panel(&label(i), r)).collect(),
                ),
            ),
        ]
    };
    if n == 1 {
        errln!("report: plotted {} control samples", trace.len());
    } else {
        errln!("report: plotted {} control samples of {n} joints", trace.len());
    }
    let mut written = render(dir, figures)?;
    let lat: Vec<f64> = trace.iter().map(|t| t.state.wake_latency_ns as f64 / 1e3).collect();
    plot_latency(dir, name, &lat, &mut written)?;
    Ok(written)
}

/// Render each (file name, figure) into `dir`; returns the paths written.
fn render<const N: usize>(dir: &Path, figures: [(&str, Figure); N]) -> Result<Vec<String>> {
    let mut written = Vec::new();
    for (file, fig) in figures {
        let path = dir.join(file);
        fig.render_png(&path)?;
        written.push(path.display().to_string());
    }
    Ok(written)
}

/// The wake-up latency figure of a real-time run into `dir`, added to `written`.
fn plot_latency(dir: &Path, name: &str, lat: &[f64], written: &mut Vec<String>) -> Result<()> {
    // A lockstep run has no wake-ups (every latency is 0): no histogram, said so.
    if lat.iter().any(|&v| v > 0.0) {
        let title = format!("{name}: controller wake-up latency (actual wake - deadline)");
        if let Some(fig) = latency_figure(&title, lat, LATENCY_BIN_US) {
            let path = dir.join("wake_latency.png");
            fig.render_png(&path)?;
            written.push(path.display().to_string());
            errln!("report: wake-up latency histogram of {} cycles", lat.len());
        }
    } else {
        errln!("report: no wake-up latencies in this run (lockstep): wake_latency.png not drawn");
    }
    Ok(())
}
