//! A run's verdict: `OK` only when the loop ran as designed, `DEGRADED` when it ran but broke a
//! stated rule, `FAILED` when a process failed, the record lost data or a safety stop ended it —
//! each with the rules it broke, in words and figures, and for a timing rule the cause measured
//! on the host.
//!
//! Why rules and not one threshold: the old rule ("more than half the periods missed fails")
//! called a run `OK` whose host had wrecked it — 22 % of its periods missed, loop delay four times
//! the delay margin, tracking four times worse than `simulate` — while a stricter single number
//! failed a 0.5 s CI run for one hypervisor stall. Each rule here asks one question a control
//! engineer asks of a run, with a threshold that means the same for a 0.5 s run and a 10 s one
//! (a fraction of the run, or a duration the plant's own watchdog defines), and the verdict names
//! the rule, so a DEGRADED run is not silently compared with a clean one. docs/LAUNCH.md lists
//! every rule, its threshold and why.
//!
//! One function, [`judge`], for every place a verdict is given: `launch` (which adds what only
//! the supervisor knows, a process that failed), the logger (the file's `verdict` metadata) and
//! `report RUN` (recomputed from the file alone, also for a run recorded before verdicts).

use crate::cpu_time::CpuShare;
use crate::report::{ControllerEnd, ControllerReport, PlantEnd, PlantReport, RunMode};
use serde::{Deserialize, Serialize};
use std::fmt;

/// How a run went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Verdict {
    /// The loop ran as designed: no rule broken.
    #[serde(rename = "OK")]
    Ok,
    /// It ran to its end, but a rule was broken: its figures are not those of the design.
    #[serde(rename = "DEGRADED")]
    Degraded,
    /// A process failed, the record lost data, or a safety stop ended the run.
    #[serde(rename = "FAILED")]
    Failed,
}

impl Verdict {
    /// The exit code of `launch` for it: 0, 3 (2 is a usage error), 1.
    pub fn exit_code(self) -> u8 {
        match self {
            Self::Ok => 0,
            Self::Degraded => 3,
            Self::Failed => 1,
        }
    }
    /// As printed: `OK`, `DEGRADED`, `FAILED`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Ok => "OK",
            Self::Degraded => "DEGRADED",
            Self::Failed => "FAILED",
        }
    }
}

impl fmt::Display for Verdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The missed periods a real-time run may have: 1 % of them.
pub const MAX_MISSED_FRACTION: f64 = 0.01;
/// The motor time at its torque limit a run may have: 1 % of its commands.
pub const MAX_SATURATED_FRACTION: f64 = 0.01;
/// Tracking no worse than `simulate`'s for the same config by this factor ...
pub const TRACKING_RATIO: f64 = 1.25;
/// ... plus this [Nm] (a run within 0.1 Nm of a near-perfect simulation is not degraded).
pub const TRACKING_FLOOR_NM: f64 = 0.1;
/// Steal on the controller's CPU above this [%] is named as the cause of a timing rule.
pub const STEAL_CAUSE_PCT: f64 = 2.0;

/// One broken rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Finding {
    /// The rule's name (docs/LAUNCH.md): `process`, `record`, `safety_stop`, `no_controller`,
    /// `missed_periods`, `stall`, `loop_delay`, `watchdog`, `stale_sensor`, `saturation`,
    /// `tracking`.
    pub rule: String,
    /// What breaking it makes of the run.
    pub verdict: Verdict,
    /// What happened, with the figures and the threshold.
    pub reason: String,
}

/// A run's verdict, the rules it broke, and the cause of its timing findings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Judgement {
    /// The worst of the findings' verdicts (`OK` without any).
    pub verdict: Verdict,
    /// Every rule broken, the worst first.
    pub findings: Vec<Finding>,
    /// For a broken timing rule: the host's stolen time, an overrun, or late wake-ups, measured.
    pub cause: Option<String>,
}

impl Judgement {
    /// One line for people: `OK`, or `DEGRADED: rule: reason; rule: reason (cause: ...)`.
    pub fn summary(&self) -> String {
        if self.findings.is_empty() {
            return self.verdict.to_string();
        }
        let reasons: Vec<String> = self.findings.iter().map(|f| format!("{}: {}", f.rule, f.reason)).collect();
        let cause = self.cause.as_ref().map_or(String::new(), |c| format!(" (cause: {c})"));
        format!("{}: {}{cause}", self.verdict, reasons.join("; "))
    }
}

/// `simulate`'s tracking for the same config: what the run is compared with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// rms e of the joint the summaries follow [Nm].
    pub rms_e_nm: f64,
}

/// The figures a config's verdict is held to that take computing: the loop analysis's delay
/// margin and `simulate`'s reference (`flexjoint_sim::verdict::figures`). The logger computes
/// them for the file's verdict and puts them in its report, so that `launch` does not simulate
/// the scenario a second time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ConfigFigures {
    /// The loop's delay margin [us] (the smallest over the joints; None if unstable).
    pub delay_margin_us: Option<f64>,
    /// `simulate`'s tracking (None if it does not run to its end or has none).
    pub reference: Option<Reference>,
}

impl ConfigFigures {
    /// The evidence of `cfg` with these figures: period, watchdog, the controller's CPU, the
    /// delay margin and the reference; the caller adds the run's reports, losses and failures.
    pub fn evidence<'a>(self, cfg: &crate::config::Config) -> Evidence<'a> {
        Evidence {
            period_s: cfg.timing.period_s,
            command_watchdog_s: cfg.plant.command_watchdog_s,
            controller_cpu: cfg.realtime.controller_cpu,
            delay_margin_us: self.delay_margin_us,
            reference: self.reference,
            ..Default::default()
        }
    }
}

/// Everything a verdict is judged on.
#[derive(Debug, Clone, Default)]
pub struct Evidence<'a> {
    /// Real time or lockstep (the timing rules are real time's only).
    pub mode: Option<RunMode>,
    /// `timing.period_s` [s].
    pub period_s: f64,
    /// `plant.command_watchdog_s` [s]: the longest stall the plant rides out on its last command.
    pub command_watchdog_s: f64,
    /// `realtime.controller_cpu`.
    pub controller_cpu: usize,
    /// The loop's delay margin [us] (`flexjoint analyze`; None if unstable without delay).
    pub delay_margin_us: Option<f64>,
    /// The controller's report (None: it wrote none).
    pub controller: Option<&'a ControllerReport>,
    /// The plant's report (None: an external driver, or it wrote none).
    pub plant: Option<&'a PlantReport>,
    /// Whether a plant report is expected (plant-sim ran).
    pub plant_expected: bool,
    /// Samples missing from the record, per channel.
    pub lost: Vec<(String, u64)>,
    /// Messages of the record that do not decode.
    pub undecodable: u64,
    /// What the supervisor saw fail (a process, a signal, the report's output).
    pub failure: Option<String>,
    /// `simulate`'s tracking for the same config, where the run can be compared.
    pub reference: Option<Reference>,
}

fn pct(x: f64) -> String {
    if x >= 10.0 { format!("{x:.0} %") } else { format!("{x:.1} %") }
}

fn at(t: Option<f64>) -> String {
    t.map_or(String::new(), |t| format!(" at t = {t:.3} s"))
}

/// Judge a run.
pub fn judge(e: &Evidence<'_>) -> Judgement {
    let mut f: Vec<Finding> = Vec::new();
    let mut add = |rule: &str, verdict: Verdict, reason: String| {
        f.push(Finding { rule: rule.to_owned(), verdict, reason });
    };
    use Verdict::{Degraded, Failed};
    if let Some(why) = &e.failure {
        add("process", Failed, why.clone());
    }
    if let Some(r) = record_loss(&e.lost) {
        add(&r.rule, r.verdict, r.reason);
    }
    if e.undecodable > 0 {
        add("record", Failed, format!("{} message(s) of the record do not decode", e.undecodable));
    }
    if let Some(PlantEnd::SafetyStop(why)) = e.plant.map(|p| &p.timing.end) {
        add("safety_stop", Failed, format!("the plant stopped on a safety limit: {why}"));
    }
    let Some(c) = e.controller else {
        // A process that failed explains a missing report; without one, the missing report is the finding.
        if e.failure.is_none() {
            add("no_controller", Failed, "the controller wrote no report: the run cannot be judged".to_owned());
        }
        return finish(f, None);
    };
    match &c.end {
        ControllerEnd::PlantSilent(s) => add(
            "safety_stop",
            Failed,
            format!("the plant went silent for {s} s without a SHUTDOWN sample; the controller commanded zero torque"),
        ),
        ControllerEnd::SecondSensorSource => add(
            "safety_stop",
            Failed,
            format!(
                "a second sensor source ({} samples refused): the run was ended",
                c.timing.sensor_samples_from_second_publisher
            ),
        ),
        _ => {}
    }
    let t = &c.timing;
    let real_time = e.mode.unwrap_or(c.mode) == RunMode::RealTime;
    let mut timing_broken = false;
    if real_time {
        let periods = t.cycles + t.missed_periods;
        let missed = t.missed_periods as f64 / periods.max(1) as f64;
        let stall = &c.longest_stall;
        let stall_ms = stall.size as f64 * e.period_s * 1e3;
        if missed > MAX_MISSED_FRACTION {
            let shape = if stall.size == t.missed_periods {
                format!("one stall of {stall_ms:.1} ms{}", at(stall.at_s))
            } else {
                format!("the longest run {} in a row ({stall_ms:.1} ms){}", stall.size, at(stall.at_s))
            };
            add(
                "missed_periods",
                Degraded,
                format!(
                    "missed {} of {periods} periods ({}, more than {}): {shape}",
                    t.missed_periods,
                    pct(100.0 * missed),
                    pct(100.0 * MAX_MISSED_FRACTION)
                ),
            );
            timing_broken = true;
        }
        if stall.size > 0 && stall_ms + 1e-9 >= e.command_watchdog_s * 1e3 {
            add(
                "stall",
                Degraded,
                format!(
                    "the loop stood still {stall_ms:.1} ms{} ({} periods), as long as the plant's command watchdog ({:.1} ms)",
                    at(stall.at_s),
                    stall.size,
                    e.command_watchdog_s * 1e3
                ),
            );
            timing_broken = true;
        }
        if let (Some(p), Some(margin)) = (e.plant, e.delay_margin_us)
            && p.timing.loop_delay.count > 0
        {
            let p999 = p.timing.loop_delay.p999_ns as f64 / 1e3;
            if p999 > margin {
                add(
                    "loop_delay",
                    Degraded,
                    format!(
                        "loop delay p99.9 {p999:.0} us exceeds the loop's delay margin {margin:.0} us (flexjoint analyze)"
                    ),
                );
                timing_broken = true;
            }
        }
        if let Some(p) = e.plant
            && p.watchdog_trips > 0
        {
            add(
                "watchdog",
                Degraded,
                format!(
                    "the plant's command watchdog tripped {} time(s) (zero torque for up to {:.1} ms)",
                    p.watchdog_trips, p.longest_watchdog_safe_torque_ms
                ),
            );
            timing_broken = true;
        }
        if c.stale_cycles > 0 {
            add(
                "stale_sensor",
                Degraded,
                format!("{} cycle(s) commanded zero torque on a stale sensor", c.stale_cycles),
            );
            timing_broken = true;
        }
    }
    let commands = t.commands.max(1) as f64;
    let saturated = c.saturated_commands as f64 / commands;
    if saturated > MAX_SATURATED_FRACTION {
        add(
            "saturation",
            Degraded,
            format!(
                "a motor was at its torque limit in {} of {} commands ({}, more than {}): the loop was not the linear one analysed",
                c.saturated_commands,
                t.commands,
                pct(100.0 * saturated),
                pct(100.0 * MAX_SATURATED_FRACTION)
            ),
        );
    }
    if let (Some(r), Some(rms), 0) = (e.reference, c.metrics.rms_e, c.retunes) {
        let limit = TRACKING_RATIO * r.rms_e_nm + TRACKING_FLOOR_NM;
        if rms > limit {
            add(
                "tracking",
                Degraded,
                format!(
                    "rms e {rms:.3} Nm against {:.3} Nm in simulate for the same config (more than {TRACKING_RATIO} x + {TRACKING_FLOOR_NM} Nm)",
                    r.rms_e_nm
                ),
            );
        }
    }
    if e.plant_expected && e.plant.is_none() && e.failure.is_none() {
        add("process", Failed, "the plant wrote no report".to_owned());
    }
    let cause = timing_broken.then(|| cause(c, e.controller_cpu, e.period_s));
    finish(f, cause)
}

/// The `record` finding of samples missing from a record, if any are.
fn record_loss(lost: &[(String, u64)]) -> Option<Finding> {
    let list: Vec<String> = lost.iter().filter(|(_, n)| *n > 0).map(|(t, n)| format!("{t} {n}")).collect();
    (!list.is_empty()).then(|| Finding {
        rule: "record".to_owned(),
        verdict: Verdict::Failed,
        reason: format!("the logger lost samples ({}): the record is incomplete", list.join(", ")),
    })
}

impl Judgement {
    /// This judgement for a record that also lost `lost` samples: a remote logger's file, whose
    /// run was judged at the robot (where the config's URDF and the reports are) without its own
    /// losses.
    pub fn with_record_losses(self, lost: &[(String, u64)]) -> Self {
        let mut findings = self.findings;
        findings.extend(record_loss(lost));
        finish(findings, self.cause)
    }
}

fn finish(mut findings: Vec<Finding>, cause: Option<String>) -> Judgement {
    findings.sort_by_key(|f| std::cmp::Reverse(f.verdict));
    let verdict = findings.first().map_or(Verdict::Ok, |f| f.verdict);
    Judgement { verdict, findings, cause }
}

/// Why the timing rules broke, from the host's counters and the loop's own figures.
///
/// An overrun (wake-up to command past a period) is the loop's own fault only when its
/// computation took that long (`exec.max_ns` over the period). With the computation inside the
/// period, the overrunning cycle was held mid-way (preempted, or the process stopped), which is the
/// host's doing, and the cause says so. The execution time is wall time from wake-up to command
/// less the wait for a late sample, so a hold inside the computation itself (its few µs) still
/// counts as execution and reads as the loop's overrun: telling the two apart would take the
/// thread's CPU clock in every cycle, which the loop does not read.
fn cause(c: &ControllerReport, cpu: usize, period_s: f64) -> String {
    let steal = |cpu: usize| c.host_cpu.iter().find(|s| s.cpu == cpu).map(|s| s.steal_pct);
    let worst = &c.worst_wake;
    let late = format!("worst wake-up {:.1} ms late{}", worst.size as f64 / 1e6, at(worst.at_s));
    let others: Vec<&CpuShare> = c.host_cpu.iter().filter(|s| s.cpu != cpu && s.steal_pct >= STEAL_CAUSE_PCT).collect();
    let elsewhere = if others.is_empty() {
        String::new()
    } else {
        let l: Vec<String> = others.iter().map(|s| format!("{} of CPU {}", pct(s.steal_pct), s.cpu)).collect();
        format!(", and {}", l.join(", "))
    };
    let exec_max_us = c.timing.exec.max_ns as f64 / 1e3;
    let computation_overran = c.timing.overruns > 0 && exec_max_us > period_s * 1e6;
    let held = if c.timing.overruns > 0 && !computation_overran {
        format!("; {} cycle(s) held past a period mid-way (execution max {exec_max_us:.0} us)", c.timing.overruns)
    } else {
        String::new()
    };
    match steal(cpu) {
        Some(s) if s >= STEAL_CAUSE_PCT => {
            format!("the host stole {} of CPU {cpu} (the controller's){elsewhere} during the run; {late}{held}", pct(s))
        }
        _ if computation_overran => format!(
            "the loop overran: {} cycle(s) took longer than a period (execution max {exec_max_us:.0} us); {late}",
            c.timing.overruns,
        ),
        Some(s) => format!(
            "wake-ups came late with {} of CPU {cpu} stolen: another task, an interrupt or the kernel held the CPU; {late}{held}",
            pct(s)
        ),
        None => format!("no host figures (no /proc/stat reading); {late}{held}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::TrackingMetrics;
    use crate::report::{ControllerTiming, PlantTiming, RtSettings, TimingEvent};
    use crate::timing::Percentiles;

    /// A clean 10 s real-time run of the paper's joint: 10 000 cycles, nothing missed.
    fn clean() -> (ControllerReport, PlantReport) {
        let c = ControllerReport {
            mode: RunMode::RealTime,
            end: ControllerEnd::PlantShutdown,
            control_mode: "pd+dob".to_owned(),
            timing: ControllerTiming { cycles: 10_000, commands: 10_000, ..Default::default() },
            stale_cycles: 0,
            summary_records_dropped: 0,
            metrics: TrackingMetrics { rms_e: Some(3.6), ..Default::default() },
            joints: Vec::new(),
            rt: RtSettings::default(),
            tid: 1,
            worst_wake: TimingEvent { size: 150_000, at_s: Some(2.0) },
            longest_stall: TimingEvent::default(),
            saturated_commands: 0,
            retunes: 0,
            host_cpu: vec![
                CpuShare { cpu: 0, steal_pct: 0.5, idle_pct: 60.0 },
                CpuShare { cpu: 1, steal_pct: 0.2, idle_pct: 90.0 },
            ],
        };
        let p = PlantReport {
            mode: RunMode::RealTime,
            timing: PlantTiming {
                samples_published: 10_001,
                commands_applied: 10_000,
                commands_rejected: 0,
                publish_failures: 0,
                missed_ticks: 0,
                command_seq_gaps: 0,
                loop_delay: Percentiles { count: 10_000, p999_ns: 320_000, max_ns: 390_000, ..Default::default() },
                end: PlantEnd::ScenarioComplete,
            },
            commands_from_second_publisher: 0,
            watchdog_trips: 0,
            longest_watchdog_safe_torque_ms: 0.0,
            max_abs_applied_torque_nm: 40.0,
            tick_latency: Percentiles::default(),
            rt: RtSettings::default(),
        };
        (c, p)
    }

    fn evidence<'a>(c: &'a ControllerReport, p: &'a PlantReport) -> Evidence<'a> {
        Evidence {
            mode: Some(c.mode),
            period_s: 0.001,
            command_watchdog_s: 0.005,
            controller_cpu: 1,
            delay_margin_us: Some(858.0),
            controller: Some(c),
            plant: Some(p),
            plant_expected: true,
            reference: Some(Reference { rms_e_nm: 3.58 }),
            ..Default::default()
        }
    }

    fn rules(j: &Judgement) -> Vec<&str> {
        j.findings.iter().map(|f| f.rule.as_str()).collect()
    }

    #[test]
    fn a_clean_run_is_ok_with_no_finding_and_exit_code_0() {
        let (c, p) = clean();
        let j = judge(&evidence(&c, &p));
        assert_eq!((j.verdict, j.findings.len(), j.cause.as_deref()), (Verdict::Ok, 0, None), "{j:?}");
        assert_eq!(j.summary(), "OK");
        assert_eq!(Verdict::Ok.exit_code(), 0);
    }

    /// The run of issue #30: 2248 of 10 000 periods missed, loop delay p99.9 3.6 ms, rms e
    /// 14.4 Nm, on a host that stole a third of the controller's CPU.
    #[test]
    fn the_wrecked_run_of_issue_30_is_degraded_by_each_rule_it_broke_and_the_steal_named() {
        let (mut c, mut p) = clean();
        c.timing.cycles = 7752;
        c.timing.missed_periods = 2248;
        c.longest_stall = TimingEvent { size: 23, at_s: Some(4.2) };
        c.worst_wake = TimingEvent { size: 23_000_000, at_s: Some(4.2) };
        c.metrics.rms_e = Some(14.4);
        c.host_cpu[1].steal_pct = 31.0;
        p.timing.loop_delay.p999_ns = 3_600_000;
        let j = judge(&evidence(&c, &p));
        assert_eq!(j.verdict, Verdict::Degraded);
        assert_eq!(j.verdict.exit_code(), 3);
        assert_eq!(rules(&j), ["missed_periods", "stall", "loop_delay", "tracking"]);
        assert!(j.findings[0].reason.contains("missed 2248 of 10000 periods (22 %"), "{}", j.findings[0].reason);
        assert!(j.findings[1].reason.contains("23.0 ms at t = 4.200 s"), "{}", j.findings[1].reason);
        assert!(j.findings[2].reason.contains("3600 us exceeds the loop's delay margin 858 us"));
        assert!(j.findings[3].reason.contains("rms e 14.400 Nm against 3.580 Nm"));
        let cause = j.cause.as_deref().unwrap();
        assert!(cause.starts_with("the host stole 31 % of CPU 1 (the controller's)"), "{cause}");
        assert!(cause.contains("worst wake-up 23.0 ms late at t = 4.200 s"), "{cause}");
        assert!(j.summary().starts_with("DEGRADED: missed_periods: "), "{}", j.summary());
    }

    /// A 0.5 s run with one 50 ms stall: a tenth of its periods, reported as the one stall it was.
    #[test]
    fn a_single_stall_in_a_short_run_is_named_as_one_stall() {
        let (mut c, p) = clean();
        c.timing.cycles = 450;
        c.timing.missed_periods = 50;
        c.longest_stall = TimingEvent { size: 50, at_s: Some(0.2) };
        let j = judge(&evidence(&c, &p));
        assert_eq!(rules(&j), ["missed_periods", "stall"]);
        assert!(j.findings[0].reason.contains("one stall of 50.0 ms at t = 0.200 s"), "{}", j.findings[0].reason);
    }

    #[test]
    fn each_threshold_is_where_docs_say() {
        let (mut c, mut p) = clean();
        // 1 % missed in stalls of 4 periods: neither rule; one more period: the fraction breaks.
        c.timing.cycles = 9_900;
        c.timing.missed_periods = 100;
        c.longest_stall = TimingEvent { size: 4, at_s: Some(1.0) };
        assert_eq!(judge(&evidence(&c, &p)).verdict, Verdict::Ok);
        c.timing.missed_periods = 101;
        assert_eq!(rules(&judge(&evidence(&c, &p))), ["missed_periods"]);
        // A stall as long as the watchdog (5 ms) breaks the stall rule.
        c.timing.missed_periods = 5;
        c.longest_stall = TimingEvent { size: 5, at_s: Some(1.0) };
        assert_eq!(rules(&judge(&evidence(&c, &p))), ["stall"]);
        c.longest_stall.size = 4;
        // Loop delay at the margin is fine, beyond it not.
        p.timing.loop_delay.p999_ns = 858_000;
        assert_eq!(judge(&evidence(&c, &p)).verdict, Verdict::Ok);
        p.timing.loop_delay.p999_ns = 859_000;
        assert_eq!(rules(&judge(&evidence(&c, &p))), ["loop_delay"]);
        p.timing.loop_delay.p999_ns = 300_000;
        // One watchdog trip, one stale cycle.
        p.watchdog_trips = 1;
        c.stale_cycles = 1;
        assert_eq!(rules(&judge(&evidence(&c, &p))), ["watchdog", "stale_sensor"]);
        (p.watchdog_trips, c.stale_cycles) = (0, 0);
        // Saturation: 1 % of the commands is fine, more is not.
        c.saturated_commands = 100;
        assert_eq!(judge(&evidence(&c, &p)).verdict, Verdict::Ok);
        c.saturated_commands = 101;
        assert_eq!(rules(&judge(&evidence(&c, &p))), ["saturation"]);
        c.saturated_commands = 0;
        // Tracking: 1.25 x 3.58 + 0.1 = 4.575 Nm.
        c.metrics.rms_e = Some(4.57);
        assert_eq!(judge(&evidence(&c, &p)).verdict, Verdict::Ok);
        c.metrics.rms_e = Some(4.58);
        assert_eq!(rules(&judge(&evidence(&c, &p))), ["tracking"]);
        // A run retuned live is not its config's run: not compared.
        c.retunes = 1;
        assert_eq!(judge(&evidence(&c, &p)).verdict, Verdict::Ok);
    }

    #[test]
    fn lockstep_is_judged_without_the_timing_rules() {
        let (mut c, mut p) = clean();
        c.mode = RunMode::Lockstep;
        c.timing.missed_periods = 5000;
        c.longest_stall.size = 5000;
        p.timing.loop_delay.p999_ns = 9_000_000;
        p.watchdog_trips = 3;
        assert_eq!(judge(&Evidence { mode: Some(RunMode::Lockstep), ..evidence(&c, &p) }).verdict, Verdict::Ok);
        c.saturated_commands = 5000;
        assert_eq!(rules(&judge(&Evidence { mode: Some(RunMode::Lockstep), ..evidence(&c, &p) })), ["saturation"]);
    }

    #[test]
    fn a_failed_process_lost_samples_and_safety_stops_fail_the_run_before_any_degradation() {
        let (mut c, mut p) = clean();
        c.timing.missed_periods = 5000;
        let mut e = evidence(&c, &p);
        e.lost = vec![("/joint/sensor".to_owned(), 12)];
        let j = judge(&e);
        assert_eq!(j.verdict, Verdict::Failed);
        assert_eq!(j.verdict.exit_code(), 1);
        assert_eq!(rules(&j)[0], "record");
        assert!(j.findings[0].reason.contains("/joint/sensor 12"));
        assert!(rules(&j).contains(&"missed_periods"), "the degradations are still listed: {j:?}");
        c.timing.missed_periods = 0;
        p.timing.end = PlantEnd::SafetyStop("|q| > 3 rad".to_owned());
        let j = judge(&evidence(&c, &p));
        assert_eq!((j.verdict, rules(&j)), (Verdict::Failed, vec!["safety_stop"]));
        p.timing.end = PlantEnd::ScenarioComplete;
        c.end = ControllerEnd::PlantSilent(1.0);
        assert_eq!(rules(&judge(&evidence(&c, &p))), ["safety_stop"]);
        c.end = ControllerEnd::PlantShutdown;
        let mut e = evidence(&c, &p);
        e.failure = Some("plant-sim failed: killed by signal 9 (SIGKILL)".to_owned());
        assert_eq!(rules(&judge(&e)), ["process"]);
        let e = Evidence { controller: None, ..evidence(&c, &p) };
        assert_eq!(rules(&judge(&e)), ["no_controller"]);
    }

    #[test]
    fn a_judgement_amended_with_a_records_losses_fails_and_keeps_the_rest() {
        let (mut c, p) = clean();
        c.stale_cycles = 2;
        let j = judge(&evidence(&c, &p));
        assert_eq!(j.verdict, Verdict::Degraded);
        assert_eq!(j.clone().with_record_losses(&[]), j, "nothing lost: unchanged");
        let k = j.with_record_losses(&[("/joint/sensor".to_owned(), 40), ("/plant/truth".to_owned(), 0)]);
        assert_eq!((k.verdict, rules(&k)), (Verdict::Failed, vec!["record", "stale_sensor"]));
        assert!(k.findings[0].reason.contains("(/joint/sensor 40)"), "{}", k.findings[0].reason);
    }

    #[test]
    fn without_steal_the_cause_is_an_overrun_or_late_wake_ups() {
        let (mut c, p) = clean();
        c.timing.missed_periods = 500;
        c.timing.cycles = 9_500;
        c.longest_stall = TimingEvent { size: 3, at_s: Some(1.0) };
        c.timing.overruns = 400;
        c.timing.exec.max_ns = 2_500_000;
        let j = judge(&evidence(&c, &p));
        assert!(j.cause.as_deref().unwrap().starts_with("the loop overran: 400 cycle(s)"), "{j:?}");
        c.timing.overruns = 0;
        let j = judge(&evidence(&c, &p));
        assert!(j.cause.as_deref().unwrap().starts_with("wake-ups came late with 0.2 % of CPU 1 stolen"), "{j:?}");
    }

    /// A cycle stopped mid-way (a SIGSTOP, a preemption) overruns with its computation well inside
    /// the period: the loop did not overrun, it was held, and the cause says the host held it.
    #[test]
    fn an_overrun_whose_computation_fit_the_period_is_a_held_cycle_not_the_loops_fault() {
        let (mut c, p) = clean();
        c.timing.missed_periods = 60;
        c.timing.cycles = 9_940;
        c.longest_stall = TimingEvent { size: 60, at_s: Some(1.2) };
        c.timing.overruns = 1;
        c.timing.exec.max_ns = 182_000;
        let cause = judge(&evidence(&c, &p)).cause.unwrap();
        assert!(cause.starts_with("wake-ups came late with 0.2 % of CPU 1 stolen"), "{cause}");
        assert!(cause.ends_with("; 1 cycle(s) held past a period mid-way (execution max 182 us)"), "{cause}");
        // Its computation past the period (1 ms): the loop's own overrun.
        c.timing.exec.max_ns = 1_200_000;
        let cause = judge(&evidence(&c, &p)).cause.unwrap();
        assert!(cause.starts_with("the loop overran: 1 cycle(s)"), "{cause}");
    }
}
