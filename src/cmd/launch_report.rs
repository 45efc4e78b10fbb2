//! The end-of-run report of `flexjoint launch`, assembled from the processes' own reports in the
//! run directory, read back as their typed structs (`flexjoint_common::report`). `--json` prints
//! [`LaunchReport`] as is; its keys are documented in docs/LAUNCH.md and pinned by
//! `tests/launch.rs`; `bench loop` reads it back as this same struct.

use flexjoint_common::config::Config;
use flexjoint_common::cpu_time::CpuShare;
use flexjoint_common::metrics::TrackingMetrics;
use flexjoint_common::report::TimingEvent;
use flexjoint_common::report::{
    self, BridgeReport, ControllerReport, ControllerTiming, Logged, LoggerReport, PlantReport, PlantTiming, RtSettings,
    RunMode,
};
use flexjoint_common::timing::percentile_rows;
use flexjoint_common::verdict::ConfigFigures;
use flexjoint_common::verdict::{Evidence, Judgement, Verdict, judge};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The whole run, for people and scripts.
#[derive(Debug, Serialize, Deserialize)]
pub struct LaunchReport {
    /// The run's verdict (OK, DEGRADED, FAILED), every rule it broke and the cause of its timing
    /// findings (docs/LAUNCH.md, `flexjoint_common::verdict`).
    pub verdict: Judgement,
    /// False only when the verdict is FAILED (a DEGRADED run ran to its end, its record whole).
    pub ok: bool,
    /// Why it failed: the process, or the first FAILED rule's reason.
    pub failure: Option<String>,
    /// Real time or lockstep.
    pub mode: RunMode,
    /// The control period `timing.period_s` [s].
    #[serde(default)]
    pub period_s: f64,
    /// Control mode.
    pub control_mode: String,
    /// Scenario reference.
    pub scenario: String,
    /// Instance name.
    pub instance: String,
    /// The run directory.
    pub run_dir: String,
    /// The MCAP file, if written.
    pub mcap: Option<String>,
    /// How each process ended ("exit code 0", "killed by signal 9 (SIGKILL)").
    pub processes: BTreeMap<String, String>,
    /// Controller timing: wake_latency, period, exec, sensor_age (percentiles in ns) and counters.
    pub controller_timing: Option<ControllerTiming>,
    /// The latest wake-up (ns) and when (s from the plant's first sample).
    #[serde(default)]
    pub worst_wake: Option<TimingEvent>,
    /// The longest run of missed periods and when it began.
    #[serde(default)]
    pub longest_stall: Option<TimingEvent>,
    /// Per CPU over the controller's run: the hypervisor's steal and the idle time [%].
    #[serde(default)]
    pub host_cpu: Vec<CpuShare>,
    /// Plant: loop_delay percentiles (ns), missed ticks, commands, end.
    pub plant_timing: Option<PlantTiming>,
    /// Tracking metrics (the definitions of `flexjoint simulate`) of the joint the summaries
    /// follow: the paper's joint, an arm's stepped joint (`scenario.arm_step_joint`) or joint 1.
    pub metrics: Option<TrackingMetrics>,
    /// Every joint's tracking metrics, joint 1 first.
    #[serde(default)]
    pub joint_metrics: Vec<TrackingMetrics>,
    /// Per MCAP channel: messages and sequence gaps; file size.
    pub logged: Option<Logged>,
    /// Real-time settings obtained and refused, per process.
    pub rt: BTreeMap<String, RtSettings>,
    /// `.hgrm` histogram files written.
    pub hgrm_files: Vec<String>,
    /// The loop's delay margin [us] from `flexjoint analyze`, an arm's smallest over its joints
    /// (null if a loop is unstable without delay): compare with `plant_timing.loop_delay.max_ns`.
    pub delay_margin_us: Option<f64>,
    /// With `--keep-running-without-logger`: how and when the logger died (the run went on).
    pub logger_lost: Option<String>,
    /// With `--external-plant`: the driver that ran the joint (its command, or the process found
    /// by its sensor publisher); then there is no plant report and no loop delay measured by the
    /// stack (docs/DRIVER.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub external_driver: Option<String>,
    /// With `--zenoh-listen`/`--zenoh-connect`: the Zenoh bridge's report (null without a bridge).
    #[serde(default)]
    pub bridge: Option<BridgeReport>,
    /// The bridge failed or died: how (the run went on without remote access).
    #[serde(default)]
    pub bridge_lost: Option<String>,
    /// Reports that were in the run directory but could not be read (a broken or foreign file).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unreadable_reports: Vec<String>,
}

/// The processes' reports of one run directory.
struct Reports {
    controller: Option<ControllerReport>,
    plant: Option<PlantReport>,
    logger: Option<LoggerReport>,
    bridge: Option<BridgeReport>,
    unreadable: Vec<String>,
}

impl Reports {
    fn read(dir: &Path) -> Self {
        fn take<T: serde::de::DeserializeOwned>(dir: &Path, file: &str, unreadable: &mut Vec<String>) -> Option<T> {
            report::read_in(dir, file).unwrap_or_else(|e| {
                unreadable.push(e.to_string());
                None
            })
        }
        let mut unreadable = Vec::new();
        let controller = take(dir, report::CONTROLLER_REPORT, &mut unreadable);
        let plant = take(dir, report::PLANT_REPORT, &mut unreadable);
        let logger = take(dir, report::LOGGER_REPORT, &mut unreadable);
        let bridge = take(dir, report::BRIDGE_REPORT, &mut unreadable);
        Self { controller, plant, logger, bridge, unreadable }
    }
}

/// The verdict of a run from the processes' reports, with what only the caller knows
/// (`failure`: a process the supervisor saw fail). The logger's lost samples count when it wrote
/// its report (a logger that died is `launch`'s failure, or, with
/// `--keep-running-without-logger`, its warning).
fn judge_reports(
    r: &Reports,
    cfg: &Config,
    lockstep: bool,
    failure: Option<&str>,
    plant_expected: bool,
    figures: ConfigFigures,
) -> Judgement {
    judge(&Evidence {
        mode: Some(RunMode::of(lockstep)),
        controller: r.controller.as_ref(),
        plant: r.plant.as_ref(),
        plant_expected,
        lost: r.logger.as_ref().map(|l| l.logged.lost()).unwrap_or_default(),
        failure: failure.map(str::to_owned),
        ..figures.evidence(cfg)
    })
}

/// Assemble the report; `external_driver`: the driver that ran the joint instead of plant-sim
/// (then no plant report is expected). The config's figures (its delay margin and simulated
/// reference) are the logger's, from its report, when it judged its file with them; else computed
/// here.
pub fn collect(
    dir: &Path,
    cfg: &Config,
    lockstep: bool,
    outcome: &[(&'static str, String)],
    failure: Option<&str>,
    external_driver: Option<String>,
) -> LaunchReport {
    let reports = Reports::read(dir);
    let figures =
        reports.logger.as_ref().and_then(|l| l.verdict_figures).unwrap_or_else(|| flexjoint_sim::verdict::figures(cfg));
    let verdict = judge_reports(&reports, cfg, lockstep, failure, external_driver.is_none(), figures);
    let failed = verdict.findings.iter().find(|f| f.verdict == Verdict::Failed);
    let failure = failure.map(str::to_owned).or_else(|| failed.map(|f| f.reason.clone()));
    let mut rt = BTreeMap::new();
    if let Some(c) = &reports.controller {
        rt.insert("controller".to_owned(), c.rt.clone());
    }
    if let Some(p) = &reports.plant {
        let role = if external_driver.is_some() { "driver" } else { "plant-sim" };
        rt.insert(role.to_owned(), p.rt.clone());
    }
    let mut hgrm_files: Vec<String> = std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "hgrm"))
                .map(|p| p.display().to_string())
                .collect()
        })
        .unwrap_or_default();
    hgrm_files.sort();
    let mcap = dir.join(flexjoint_nodes::logger::MCAP_FILE);
    LaunchReport {
        ok: verdict.verdict != Verdict::Failed,
        verdict,
        failure,
        mode: RunMode::of(lockstep),
        period_s: cfg.timing.period_s,
        control_mode: cfg.controller.mode.to_string(),
        scenario: cfg.scenario_name().to_owned(),
        instance: cfg.instance.to_string(),
        run_dir: dir.display().to_string(),
        mcap: mcap.exists().then(|| mcap.display().to_string()),
        processes: outcome.iter().map(|(k, v)| ((*k).to_owned(), v.clone())).collect(),
        controller_timing: reports.controller.as_ref().map(|c| c.timing.clone()),
        worst_wake: reports.controller.as_ref().filter(|c| c.mode == RunMode::RealTime).map(|c| c.worst_wake),
        longest_stall: reports.controller.as_ref().filter(|c| c.mode == RunMode::RealTime).map(|c| c.longest_stall),
        host_cpu: reports.controller.as_ref().map_or(Vec::new(), |c| c.host_cpu.clone()),
        plant_timing: reports.plant.as_ref().map(|p| p.timing.clone()),
        metrics: reports.controller.as_ref().map(|c| c.metrics),
        joint_metrics: reports.controller.as_ref().map_or(Vec::new(), |c| c.joints.clone()),
        logged: reports.logger.map(|l| l.logged),
        rt,
        hgrm_files,
        // The smallest over the joints' loops (the paper's joint: its own).
        delay_margin_us: figures.delay_margin_us,
        logger_lost: None,
        external_driver,
        bridge: reports.bridge,
        bridge_lost: None,
        unreadable_reports: reports.unreadable,
    }
}

/// The percentile table (µs) of the controller's histograms, plus the plant's loop delay: one
/// definition for `launch`, `report` and `bench loop`.
pub fn timing_table(controller: &ControllerTiming, plant: Option<&PlantTiming>) -> String {
    let mut rows = vec![
        ("wake-up latency", Some(&controller.wake_latency)),
        ("period", Some(&controller.period)),
        ("execution time", Some(&controller.exec)),
        ("sensor age", Some(&controller.sensor_age)),
    ];
    if let Some(p) = plant {
        rows.push(("loop delay (plant)", Some(&p.loop_delay)));
    }
    percentile_rows(&rows)
}

/// Print only the timing part of a `launch --json` report (for `bench loop`).
pub fn print_timing(report: &LaunchReport) {
    let Some(c) = &report.controller_timing else {
        out!("(no controller report)\n");
        return;
    };
    let mut s = timing_table(c, report.plant_timing.as_ref());
    s += &format!(
        "missed periods {}, overruns {}; {}\n",
        c.missed_periods,
        c.overruns,
        report.rt.get("controller").map_or("?", |r| r.rt.as_str())
    );
    out!("{s}");
}

/// The host's share of each CPU and the loop's worst moments, one line each (real time).
pub fn host_text(host: &[CpuShare], worst: Option<&TimingEvent>, stall: Option<&TimingEvent>, period_s: f64) -> String {
    let mut s = String::new();
    if !host.is_empty() {
        let cpus: Vec<String> = host
            .iter()
            .map(|c| format!("CPU {} stolen {:.1} %, idle {:.1} %", c.cpu, c.steal_pct, c.idle_pct))
            .collect();
        s += &format!("host over the run: {}\n", cpus.join("; "));
    }
    let when = |t: Option<f64>| t.map_or(String::new(), |t| format!(" at t = {t:.3} s"));
    if let Some(w) = worst.filter(|w| w.size > 0) {
        s += &format!("worst wake-up: {:.1} us late{}", w.size as f64 / 1e3, when(w.at_s));
        match stall.filter(|st| st.size > 0) {
            Some(st) => {
                s += &format!(
                    "; longest stall: {} periods missed in a row ({:.1} ms){}\n",
                    st.size,
                    st.size as f64 * period_s * 1e3,
                    when(st.at_s)
                )
            }
            None => s += "; no period missed\n",
        }
    }
    s
}

/// The verdict for people: `result: OK`, or the verdict, then each broken rule and the cause.
pub fn verdict_text(v: &Judgement) -> String {
    let mut s = format!("result: {}\n", v.verdict);
    for f in &v.findings {
        s += &format!("  {} {}: {}\n", f.verdict, f.rule, f.reason);
    }
    if let Some(c) = &v.cause {
        s += &format!("  cause: {c}\n");
    }
    s
}

/// Print the report for people.
pub fn print(r: &LaunchReport) {
    let mut s = String::new();
    s += &format!("== flexjoint launch: {} / {} / {}, instance {:?}\n", r.mode, r.control_mode, r.scenario, r.instance);
    if let Some(c) = &r.controller_timing {
        if r.mode == RunMode::RealTime {
            s += &timing_table(c, r.plant_timing.as_ref());
        }
        s += &format!(
            "cycles {}, commands {}, missed periods {}, overruns {}, late samples {}, cycles without a new sample {}\n",
            c.cycles, c.commands, c.missed_periods, c.overruns, c.late_samples, c.cycles_without_new_sample
        );
    }
    if let (None, Some(d)) = (&r.plant_timing, &r.external_driver) {
        let delay = if r.mode == RunMode::RealTime { ", so no loop delay was measured" } else { "" };
        s += &format!(
            "plant: no plant report: external driver ({d}); it wrote no plant_report.json{delay} (docs/DRIVER.md)\n"
        );
    }
    if let Some(p) = &r.plant_timing {
        let whose = r.external_driver.as_ref().map_or(String::new(), |d| format!(" (external driver {d}: its report)"));
        s += &format!(
            "plant{whose}: {} samples, {} commands applied, {} missed ticks\n",
            p.samples_published, p.commands_applied, p.missed_ticks
        );
        if r.mode == RunMode::RealTime {
            let worst_us = (p.loop_delay.count > 0).then(|| p.loop_delay.max_ns as f64 / 1e3);
            s += &format!(
                "loop delay: worst {} us vs the loop's delay margin {} us (flexjoint analyze){}\n",
                worst_us.map_or("-".to_owned(), |v| format!("{v:.0}")),
                r.delay_margin_us.map_or("-".to_owned(), |v| format!("{v:.0}")),
                match (worst_us, r.delay_margin_us) {
                    (Some(w), Some(m)) if w > m => " -- EXCEEDED in some cycles",
                    _ => "",
                }
            );
        }
    }
    if r.mode == RunMode::RealTime {
        s += &host_text(&r.host_cpu, r.worst_wake.as_ref(), r.longest_stall.as_ref(), r.period_s);
    }
    if let Some(m) = &r.metrics {
        let f = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.4}"));
        s += &format!(
            "tracking (0.5 s <= t < end): rms_e {} Nm, max_abs_e {} Nm, ss_err {} Nm, tone_amp {} Nm, rms_tau_m {} Nm\n",
            f(m.rms_e),
            f(m.max_abs_e),
            f(m.ss_err),
            f(m.tone_amp),
            f(m.rms_tau_m)
        );
    }
    for (i, m) in r.joint_metrics.iter().enumerate() {
        let f = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.4}"));
        s += &format!(
            "  joint {}: rms_e {} Nm, max_abs_e {} Nm, rms_tau_m {} Nm\n",
            i + 1,
            f(m.rms_e),
            f(m.max_abs_e),
            f(m.rms_tau_m)
        );
    }
    if let Some(l) = &r.logged {
        for (t, v) in &l.topics {
            s += &format!("logged {t:<20} {:>8} messages, {} lost\n", v.messages, v.lost);
        }
    }
    if let Some(l) = r.logged.as_ref().and_then(|l| l.live.as_ref()) {
        s += &format!(
            "live view ws://{}: {} connections ({} closed over its limit of {}), {} messages sent, {} dropped (queue full; the file has them all)\n",
            l.address, l.connections, l.closed_over_limit, l.max_clients, l.sent, l.dropped
        );
    }
    if let Some(b) = &r.bridge {
        s += &format!(
            "zenoh bridge ({}): {} messages published, {} dropped for the network, remote subscribers joined {} / left {} times, end of run {}, CPU {:.2} s in {:.1} s\n",
            b.endpoints,
            b.topics.values().map(|t| t.published).sum::<u64>(),
            b.dropped(),
            b.remote_joined,
            b.remote_left,
            if b.end_sent { "published" } else { "NOT published" },
            b.cpu_s,
            b.duration_s
        );
    }
    if let Some(l) = &r.bridge_lost {
        s += &format!("WARNING: zenoh bridge: {l}; the run went on without remote access\n");
    }
    for (role, v) in &r.rt {
        s += &format!("real-time settings, {role}: {}\n", v.rt);
        for x in &v.rt_refusals {
            s += &format!("  REFUSED: {x}\n");
        }
    }
    for (role, st) in &r.processes {
        s += &format!("process {role}: {st}\n");
    }
    for u in &r.unreadable_reports {
        s += &format!("WARNING: {u}\n");
    }
    s += &format!("run directory: {}\n", r.run_dir);
    if let Some(m) = &r.mcap {
        s += &format!("MCAP: {m}  (open it in Foxglove: see README)\n");
    }
    for h in &r.hgrm_files {
        s += &format!("histogram: {h}\n");
    }
    if let Some(l) = &r.logger_lost {
        s += &format!("WARNING: {l}; the run went on without a log (--keep-running-without-logger)\n");
    }
    s += &verdict_text(&r.verdict);
    out!("{s}");
}
