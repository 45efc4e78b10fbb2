//! The end-of-run report of `flexjoint launch`, assembled from the processes' own JSON reports in
//! the run directory. `--json` prints [`LaunchReport`] as is; its keys are documented in
//! docs/LAUNCH.md and pinned by `tests/launch.rs`.

use flexjoint_common::config::Config;
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

/// The whole run, for people and scripts.
#[derive(Debug, Serialize)]
pub struct LaunchReport {
    /// True only if every process ended cleanly and the run completed.
    pub ok: bool,
    /// Why not, naming the process.
    pub failure: Option<String>,
    /// "real-time" or "lockstep".
    pub mode: &'static str,
    /// Control mode.
    pub control_mode: String,
    /// Scenario reference.
    pub scenario: &'static str,
    /// Instance name.
    pub instance: String,
    /// The run directory.
    pub run_dir: String,
    /// The MCAP file, if written.
    pub mcap: Option<String>,
    /// How each process ended ("exit code 0", "killed by signal 9 (SIGKILL)").
    pub processes: BTreeMap<&'static str, String>,
    /// Controller timing: wake_latency, period, exec, sensor_age (percentiles in ns) and counters.
    pub controller_timing: Option<Value>,
    /// Plant: loop_delay percentiles (ns), missed ticks, commands.
    pub plant_timing: Option<Value>,
    /// Tracking metrics (the definitions of `flexjoint simulate`).
    pub metrics: Option<Value>,
    /// Per MCAP channel: messages and sequence gaps.
    pub logged: Option<Value>,
    /// Real-time settings obtained and refused, per process.
    pub rt: BTreeMap<&'static str, Value>,
    /// `.hgrm` histogram files written.
    pub hgrm_files: Vec<String>,
    /// The loop's delay margin [us] from `flexjoint analyze` (null if the loop is unstable without
    /// delay): compare with `plant_timing.loop_delay.max_ns`.
    pub delay_margin_us: Option<f64>,
    /// With `--keep-running-without-logger`: how and when the logger died (the run went on).
    pub logger_lost: Option<String>,
}

fn read(dir: &Path, file: &str) -> Option<Value> {
    serde_json::from_str(&std::fs::read_to_string(dir.join(file)).ok()?).ok()
}

fn pick(v: &Value, keys: &[&str]) -> Value {
    Value::Object(keys.iter().filter_map(|k| v.get(*k).map(|x| (k.to_string(), x.clone()))).collect())
}

/// The channels of the run's record with lost samples (the logger's `lost`), from its report;
/// empty if nothing was lost or there is no report.
pub fn samples_lost(dir: &Path) -> Vec<(String, u64)> {
    let Some(l) = read(dir, "logger_report.json") else { return Vec::new() };
    l["topics"]
        .as_object()
        .map(|t| t.iter().filter_map(|(k, v)| v["lost"].as_u64().filter(|&n| n > 0).map(|n| (k.clone(), n))).collect())
        .unwrap_or_default()
}

/// (missed periods, periods) of the controller's run, from its report: periods = cycles run +
/// periods missed.
pub fn missed_periods(dir: &Path) -> Option<(u64, u64)> {
    let c = read(dir, "controller_report.json")?;
    let missed = c["missed_periods"].as_u64()?;
    Some((missed, c["cycles"].as_u64()? + missed))
}

/// Assemble the report.
pub fn collect(
    dir: &Path,
    cfg: &Config,
    lockstep: bool,
    outcome: &[(&'static str, String)],
    failure: Option<&str>,
) -> LaunchReport {
    let ctrl = read(dir, "controller_report.json");
    let plant = read(dir, "plant_report.json");
    let logger = read(dir, "logger_report.json");
    let mut rt = BTreeMap::new();
    for (role, r) in [("controller", &ctrl), ("plant-sim", &plant)] {
        if let Some(r) = r {
            rt.insert(role, pick(r, &["rt", "cpu_latency", "rt_refusals"]));
        }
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
    let mcap = dir.join(flexjoint_logger::process::MCAP_FILE);
    LaunchReport {
        ok: failure.is_none(),
        failure: failure.map(str::to_owned),
        mode: if lockstep { "lockstep" } else { "real-time" },
        control_mode: cfg.controller.mode.to_string(),
        scenario: cfg.scenario.reference.as_str(),
        instance: cfg.instance.clone(),
        run_dir: dir.display().to_string(),
        mcap: mcap.exists().then(|| mcap.display().to_string()),
        processes: outcome.iter().cloned().collect(),
        controller_timing: ctrl.as_ref().map(|c| {
            pick(
                c,
                &[
                    "cycles",
                    "commands",
                    "missed_periods",
                    "overruns",
                    "late_samples",
                    "cycles_without_new_sample",
                    "sensor_seq_gaps",
                    "rejected_samples",
                    "publish_failures",
                    "wake_latency",
                    "period",
                    "exec",
                    "sensor_age",
                ],
            )
        }),
        plant_timing: plant.as_ref().map(|p| {
            pick(
                p,
                &[
                    "samples_published",
                    "commands_applied",
                    "commands_rejected",
                    "publish_failures",
                    "missed_ticks",
                    "command_seq_gaps",
                    "loop_delay",
                    "end",
                ],
            )
        }),
        metrics: ctrl.as_ref().and_then(|c| c.get("metrics").cloned()),
        logged: logger.as_ref().map(|l| pick(l, &["topics", "file_bytes", "mean_write_ns", "mb_per_hour", "live"])),
        rt,
        hgrm_files,
        delay_margin_us: flexjoint_sim::analysis::analyze(cfg, cfg.controller.mode)
            .ok()
            .and_then(|a| a.delay_margin_s)
            .map(|d| d * 1e6),
        logger_lost: None,
    }
}

fn us(v: &Value) -> String {
    v.as_u64().map_or("-".to_owned(), |ns| format!("{:.1}", ns as f64 / 1000.0))
}

/// One percentile row (µs) of a percentile object from a process report.
pub fn row(name: &str, p: Option<&Value>) -> String {
    let p = match p {
        Some(p) => p,
        None => return format!("{name:<18} (no data)\n"),
    };
    format!(
        "{:<18} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        name,
        p["count"].as_u64().unwrap_or(0),
        us(&p["min_ns"]),
        us(&p["p50_ns"]),
        us(&p["p90_ns"]),
        us(&p["p99_ns"]),
        us(&p["p999_ns"]),
        us(&p["p9999_ns"]),
        us(&p["max_ns"])
    )
}

/// The header of the percentile table.
pub fn table_header() -> String {
    format!(
        "{:<18} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "[us]", "count", "min", "p50", "p90", "p99", "p99.9", "p99.99", "max"
    )
}

/// The percentile table (µs) of a controller report's histograms, plus the plant's loop delay:
/// one definition for `launch`, `report` and `bench loop`.
pub fn timing_table(controller: &Value, plant: Option<&Value>) -> String {
    let mut s = table_header();
    for (name, key) in [
        ("wake-up latency", "wake_latency"),
        ("period", "period"),
        ("execution time", "exec"),
        ("sensor age", "sensor_age"),
    ] {
        s += &row(name, controller.get(key));
    }
    if let Some(p) = plant {
        s += &row("loop delay (plant)", p.get("loop_delay"));
    }
    s
}

/// Print only the timing part of a `launch --json` report (for `bench loop`).
pub fn print_timing(report: &Value) {
    let c = &report["controller_timing"];
    let mut s = timing_table(c, report.get("plant_timing"));
    s += &format!(
        "missed periods {}, overruns {}; {}\n",
        c["missed_periods"], c["overruns"], report["rt"]["controller"]["rt"]
    );
    out!("{s}");
}

/// Print the report for people.
pub fn print(r: &LaunchReport) {
    let mut s = String::new();
    s += &format!("== flexjoint launch: {} / {} / {}, instance {:?}\n", r.mode, r.control_mode, r.scenario, r.instance);
    if let Some(c) = &r.controller_timing {
        if r.mode == "real-time" {
            s += &timing_table(c, r.plant_timing.as_ref());
        }
        s += &format!(
            "cycles {}, commands {}, missed periods {}, overruns {}, late samples {}, cycles without a new sample {}\n",
            c["cycles"],
            c["commands"],
            c["missed_periods"],
            c["overruns"],
            c["late_samples"],
            c["cycles_without_new_sample"]
        );
    }
    if let Some(p) = &r.plant_timing {
        s += &format!(
            "plant: {} samples, {} commands applied, {} missed ticks\n",
            p["samples_published"], p["commands_applied"], p["missed_ticks"]
        );
        if r.mode == "real-time" {
            let worst = p["loop_delay"]["max_ns"].as_f64().map(|v| v / 1e3);
            s += &format!(
                "loop delay: worst {} us vs the loop's delay margin {} us (flexjoint analyze){}\n",
                worst.map_or("-".to_owned(), |v| format!("{v:.0}")),
                r.delay_margin_us.map_or("-".to_owned(), |v| format!("{v:.0}")),
                match (worst, r.delay_margin_us) {
                    (Some(w), Some(m)) if w > m => " -- EXCEEDED in some cycles",
                    _ => "",
                }
            );
        }
    }
    if let Some(m) = &r.metrics {
        let f = |k: &str| m[k].as_f64().map_or("-".to_owned(), |v| format!("{v:.4}"));
        s += &format!(
            "tracking (0.5 s <= t < end): rms_e {} Nm, max_abs_e {} Nm, ss_err {} Nm, tone_amp {} Nm, rms_tau_m {} Nm\n",
            f("rms_e"),
            f("max_abs_e"),
            f("ss_err"),
            f("tone_amp"),
            f("rms_tau_m")
        );
    }
    if let Some(topics) = r.logged.as_ref().and_then(|l| l["topics"].as_object()) {
        for (t, v) in topics {
            s += &format!("logged {t:<20} {:>8} messages, {} lost\n", v["messages"], v["lost"]);
        }
    }
    if let Some(l) = r.logged.as_ref().map(|l| &l["live"]).filter(|l| l.is_object()) {
        s += &format!(
            "live view ws://{}: {} connections, {} messages sent, {} dropped (queue full; the file has them all)\n",
            l["address"].as_str().unwrap_or("?"),
            l["connections"],
            l["sent"],
            l["dropped"]
        );
    }
    for (role, v) in &r.rt {
        s += &format!("real-time settings, {role}: {}\n", v["rt"].as_str().unwrap_or("?"));
        if let Some(refusals) = v["rt_refusals"].as_array() {
            for x in refusals {
                s += &format!("  REFUSED: {}\n", x.as_str().unwrap_or("?"));
            }
        }
    }
    for (role, st) in &r.processes {
        s += &format!("process {role}: {st}\n");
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
    s += if r.ok { "result: OK\n" } else { "result: FAILED\n" };
    out!("{s}");
}
