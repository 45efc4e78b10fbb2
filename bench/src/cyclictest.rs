//! Real `cyclictest` (Debian package `rt-tests`) as the yardstick of `bench compare`.
//!
//! Why an external program: a home-made floor shares whatever handicap the stack has (it did: it
//! held no PM QoS request, see docs/REALTIME.md), so agreeing with it proves little. cyclictest is
//! the community's reference for wake-up latency. It is run with the controller's settings — the
//! same CPU (`-a`), SCHED_FIFO priority (`-p`, `--policy=fifo`), interval (`-i`), memory locking
//! (`-m`) and CPU latency request (`--latency=N`, or `--laptop` when the config leaves the idle
//! policy alone) — for a fixed number of loops (`-l`), one thread, and its `--json` histogram is
//! read back.
//!
//! Units: cyclictest's histogram has 1 µs buckets of truncated latencies (bucket k holds
//! [k, k + 1) µs); a bucket is recorded at its middle, k µs + 500 ns, so its percentiles compare
//! with the stack's nanosecond histograms within ±0.5 µs. Latencies beyond the histogram's range
//! (`-h`, 20 ms here) are the cycles missing from the buckets; they are recorded at the reported
//! maximum (an upper bound).

use flexjoint_common::config::Config;
use flexjoint_common::timing::new_histogram;
use hdrhistogram::Histogram;
use std::collections::BTreeMap;
use std::path::Path;

/// The histogram range asked of cyclictest [us].
pub const HISTOGRAM_US: u64 = 20_000;

/// A cyclictest run failed or its output could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CyclictestError {
    /// No `cyclictest` on the PATH.
    #[error(
        "cyclictest is not installed: install the Debian package `rt-tests` (`apt-get install rt-tests`), or compare with `--reference floor`"
    )]
    NotInstalled,
    /// It could not be started or waited for.
    #[error("cannot run cyclictest: {0}")]
    Io(#[from] std::io::Error),
    /// It exited with an error.
    #[error("cyclictest failed ({status}): {stderr}")]
    Failed {
        /// Exit status.
        status: String,
        /// What it printed on stderr.
        stderr: String,
    },
    /// Its JSON is not what cyclictest 2.x writes.
    #[error("cyclictest's JSON output cannot be read: {0}")]
    Json(String),
}

/// What cyclictest is asked to do: the controller's thread settings.
#[derive(Debug, Clone, PartialEq)]
pub struct CyclictestSettings {
    /// CPU of the measurement thread.
    pub cpu: usize,
    /// SCHED_FIFO priority.
    pub priority: u8,
    /// Interval [us].
    pub interval_us: u64,
    /// Loops to run.
    pub loops: u64,
    /// `mlockall`.
    pub lock_memory: bool,
    /// CPU latency request [us], None = `--laptop` (no request).
    pub cpu_latency_us: Option<u32>,
}

impl CyclictestSettings {
    /// The controller's settings from `cfg`, for `seconds`.
    pub fn of_controller(cfg: &Config, seconds: f64) -> Self {
        Self {
            cpu: cfg.realtime.controller_cpu,
            priority: cfg.realtime.controller_priority,
            interval_us: (cfg.timing.period_s * 1e6).round() as u64,
            loops: (seconds / cfg.timing.period_s).round().max(1.0) as u64,
            lock_memory: cfg.realtime.lock_memory,
            cpu_latency_us: cfg.realtime.cpu_latency_request_us(),
        }
    }

    /// The command-line arguments, writing the JSON to `json`.
    pub fn args(&self, json: &Path) -> Vec<String> {
        let mut a = vec![
            format!("--priority={}", self.priority),
            "--policy=fifo".to_owned(),
            format!("--interval={}", self.interval_us),
            format!("--affinity={}", self.cpu),
            "--threads=1".to_owned(),
            format!("--loops={}", self.loops),
            format!("--histogram={HISTOGRAM_US}"),
            "--quiet".to_owned(),
            format!("--json={}", json.display()),
        ];
        if self.lock_memory {
            a.push("--mlockall".to_owned());
        }
        match self.cpu_latency_us {
            Some(us) => a.push(format!("--latency={us}")),
            None => a.push("--laptop".to_owned()),
        }
        a
    }
}

/// One cyclictest run, read back.
#[derive(Debug, Clone)]
pub struct CyclictestRun {
    /// Wake-up latency [ns] (bucket middles, see the module docs).
    pub wake_latency: Histogram<u64>,
    /// Cycles cyclictest counted.
    pub cycles: u64,
    /// Cycles beyond the histogram's range.
    pub overflows: u64,
    /// Its reported maximum [us].
    pub max_us: u64,
    /// Its command line and version, as it recorded them.
    pub cmdline: String,
    /// cyclictest's version.
    pub version: String,
}

#[derive(serde::Deserialize)]
struct Json {
    #[serde(rename = "cmdline:", default)]
    cmdline: String,
    #[serde(rename = "rt_test_version:", default)]
    version: String,
    #[serde(default)]
    return_code: i64,
    thread: BTreeMap<String, JsonThread>,
}

#[derive(serde::Deserialize)]
struct JsonThread {
    #[serde(default)]
    histogram: BTreeMap<String, u64>,
    cycles: u64,
    max: u64,
}

/// Read cyclictest's `--json` output (one measurement thread).
pub fn parse_json(text: &str) -> Result<CyclictestRun, CyclictestError> {
    let j: Json = serde_json::from_str(text).map_err(|e| CyclictestError::Json(e.to_string()))?;
    if j.return_code != 0 {
        return Err(CyclictestError::Json(format!("it reports return_code {}", j.return_code)));
    }
    let mut threads = j.thread.into_values();
    let (t, extra) = (threads.next(), threads.next());
    let t = match (t, extra) {
        (Some(t), None) => t,
        _ => return Err(CyclictestError::Json("expected exactly one measurement thread".to_owned())),
    };
    let mut h = new_histogram();
    let mut bucketed = 0u64;
    for (k, n) in &t.histogram {
        let us: u64 =
            k.parse().map_err(|_| CyclictestError::Json(format!("histogram bucket {k:?} is not a number")))?;
        h.saturating_record_n(us * 1000 + 500, *n);
        bucketed += n;
    }
    if bucketed > t.cycles {
        return Err(CyclictestError::Json(format!(
            "histogram holds {bucketed} cycles, more than the {} run",
            t.cycles
        )));
    }
    let overflows = t.cycles - bucketed;
    if overflows > 0 {
        h.saturating_record_n(t.max * 1000, overflows);
    }
    Ok(CyclictestRun {
        wake_latency: h,
        cycles: t.cycles,
        overflows,
        max_us: t.max,
        cmdline: j.cmdline,
        version: j.version,
    })
}

/// Run cyclictest with `settings`; its JSON goes to a file in `dir`.
pub fn run(settings: &CyclictestSettings, dir: &Path) -> Result<CyclictestRun, CyclictestError> {
    let json = dir.join(format!("cyclictest-{}.json", std::process::id()));
    let out = std::process::Command::new("cyclictest").args(settings.args(&json)).output();
    let out = match out {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(CyclictestError::NotInstalled),
        other => other?,
    };
    let text = std::fs::read_to_string(&json);
    let _ = std::fs::remove_file(&json);
    if !out.status.success() {
        return Err(CyclictestError::Failed {
            status: out.status.to_string(),
            stderr: String::from_utf8_lossy(&out.stderr).trim().to_owned(),
        });
    }
    parse_json(&text?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::timing::Percentiles;

    /// A 1 s run of cyclictest 2.40 captured on the 2-vCPU KVM dev machine with the arguments
    /// [`CyclictestSettings::args`] gives for the default config (while a build ran: the figures
    /// are a parser fixture, not a benchmark).
    const CAPTURED: &str = include_str!("../tests/data/cyclictest-1s.json");

    #[test]
    fn captured_file_is_read_bucket_by_bucket() {
        let r = parse_json(CAPTURED).unwrap();
        assert_eq!(r.cycles, 1000);
        assert_eq!(r.wake_latency.len(), 1000);
        assert_eq!(r.version, "2.40");
        assert!(r.cmdline.starts_with("cyclictest "), "{}", r.cmdline);
        let p = Percentiles::of(&r.wake_latency);
        // From the file by hand (python): 105 buckets from 17 us, the 500th cycle in bucket 53,
        // max 186 us.
        assert_eq!((r.max_us, r.overflows), (186, 0));
        assert!((p.min_ns as f64 - 17_500.0).abs() < 20.0, "{p:?}");
        assert!((p.p50_ns as f64 - 53_500.0).abs() < 60.0, "{p:?}");
        assert!((p.max_ns as f64 - 186_500.0).abs() < 200.0, "{p:?}");
    }

    #[test]
    fn overflows_are_recorded_at_the_maximum() {
        let text = r#"{"return_code":0,"thread":{"0":{"histogram":{"10":3,"11":1},"cycles":6,"max":25000}}}"#;
        let r = parse_json(text).unwrap();
        assert_eq!((r.cycles, r.overflows), (6, 2));
        let p = Percentiles::of(&r.wake_latency);
        assert!((p.p50_ns as f64 - 10_500.0).abs() < 20.0, "{p:?}");
        assert!((p.max_ns as f64 - 25e6).abs() < 25e3, "{p:?}");
    }

    #[test]
    fn malformed_output_is_an_error_not_a_panic() {
        for bad in [
            "",
            "{}",
            r#"{"thread":{}}"#,
            r#"{"thread":{"0":{"histogram":{"x":1},"cycles":1,"max":1}}}"#,
            r#"{"thread":{"0":{"histogram":{"1":5},"cycles":1,"max":1}}}"#,
            r#"{"thread":{"0":{"cycles":1,"max":1},"1":{"cycles":1,"max":1}}}"#,
            r#"{"return_code":1,"thread":{"0":{"cycles":1,"max":1}}}"#,
        ] {
            assert!(matches!(parse_json(bad), Err(CyclictestError::Json(_))), "{bad:?}");
        }
    }

    #[test]
    fn arguments_mirror_the_controller_settings() {
        let mut cfg = Config::default();
        let a = CyclictestSettings::of_controller(&cfg, 2.0).args(Path::new("/x.json"));
        for want in [
            "--priority=80",
            "--policy=fifo",
            "--interval=1000",
            "--affinity=1",
            "--threads=1",
            "--loops=2000",
            "--mlockall",
            "--latency=0",
            "--json=/x.json",
        ] {
            assert!(a.iter().any(|x| x == want), "{want} missing from {a:?}");
        }
        cfg.realtime.cpu_dma_latency_us = -1;
        cfg.realtime.lock_memory = false;
        let a = CyclictestSettings::of_controller(&cfg, 2.0).args(Path::new("/x.json"));
        assert!(a.iter().any(|x| x == "--laptop") && !a.iter().any(|x| x == "--mlockall"), "{a:?}");
    }

    /// The real program, when it is installed (CI installs rt-tests): 1 s, read back.
    #[test]
    fn real_one_second_run_when_installed() {
        let installed = std::process::Command::new("cyclictest").arg("--help").output().is_ok();
        if !installed {
            eprintln!("cyclictest not installed: real-run test skipped");
            return;
        }
        let mut cfg = Config::default();
        cfg.realtime.controller_cpu = 0;
        let s = CyclictestSettings::of_controller(&cfg, 1.0);
        match run(&s, &std::env::temp_dir()) {
            Ok(r) => {
                assert_eq!(r.cycles, 1000);
                assert_eq!(r.wake_latency.len(), 1000);
            }
            // Without CAP_SYS_NICE cyclictest refuses SCHED_FIFO: that must be an error naming it.
            Err(CyclictestError::Failed { stderr, .. }) if unsafe { libc::geteuid() } != 0 => {
                eprintln!("cyclictest refused as non-root: {stderr}")
            }
            Err(e) => panic!("{e}"),
        }
    }
}
