//! The logger under stress and crash: a 60 s real-time run loses no sample; a SIGKILLed logger
//! leaves a file whose complete chunks are readable.

mod support;
use std::sync::Mutex;
use std::time::Duration;
use support::*;

/// Both tests run real-time stacks: one at a time.
static REALTIME: Mutex<()> = Mutex::new(());

/// `command_flags::INPUT_REJECTED`: the cycle held its last output, not a control sample.
const INPUT_REJECTED: u64 = 1 << 0;
/// `command_flags::STALE_SENSOR`: the cycle commanded zero torque, not a control sample.
const STALE_SENSOR: u64 = 1 << 2;

#[test]
fn sixty_seconds_at_1_khz_keep_every_sample() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("long");
    let out = inst.path("run");
    let o = flexjoint(&["launch", "--instance", &inst.name, "--out", &out, "--duration", "60", "--json"]);
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON report");
    assert!(ran_to_end(&o.status, &o.stderr), "{report:#}\n{}", String::from_utf8_lossy(&o.stderr));
    let (check, samples) = assert_mcap_holds_every_published_sample(&out);
    assert!(samples > 59_000, "a 60 s run at 1 kHz: {samples} samples");
    assert!(
        check["channels"]["/controller/timing"]["messages"].as_u64().unwrap() >= 55,
        "one timing summary per second"
    );
    // `report --plot` draws this run, the latency histogram over every control sample: every
    // controller state the official reader finds that is a control sample (not a stale-sensor
    // cycle, not a rejected input). How many there are depends on the host (a VM that stops the
    // stack for 10 ms costs 10 of them), what report makes of them does not.
    let states = mcap_check(&format!("{out}/flexjoint.mcap"), &["--series", "/controller/state.flags"]);
    let control_samples = states["series"]["/controller/state.flags"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f.as_u64().unwrap() & (STALE_SENSOR | INPUT_REJECTED) == 0)
        .count();
    assert!(control_samples > 55_000, "{control_samples} control samples in 60 s");
    let plots = inst.path("plots");
    let o = flexjoint(&["report", &out, "--plot", &plots]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let plotted = number_after(&err, "plotted ");
    assert_eq!(plotted as usize, control_samples, "{err}");
    assert_eq!(number_after(&err, "histogram of "), plotted, "{err}");
    for f in ["tau_d_vs_tau.png", "d_hat_vs_disturbance.png", "tau_m.png", "wake_latency.png"] {
        assert_eq!(png_size(&format!("{plots}/{f}")), (900, 40 + 2 * 320), "{f}");
    }
    inst.assert_clean_after_run();
}

#[test]
fn a_sigkilled_logger_leaves_its_complete_chunks_readable() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("crash");
    let dir = inst.path("run");
    // Small chunks so the run closes many of them before the kill.
    let cfg = inst.path("small_chunks.toml");
    std::fs::write(&cfg, "[logger]\nchunk_size_bytes = 16384\n").unwrap();
    let common = ["--config", &cfg, "--instance", &inst.name, "--duration", "30"];
    let logger = Watched::spawn("logger", &[&["logger", "--out", &dir][..], &common].concat());
    logger.wait_for_line("recording instance", Duration::from_secs(20));
    let trace = inst.path("controller_trace.csv");
    let controller = Proc::spawn("controller", &[&["controller", "--trace", &trace][..], &common].concat());
    let plant = Proc::spawn("plant-sim", &[&["plant-sim", "--wait-subscribers", "2"][..], &common].concat());
    std::thread::sleep(Duration::from_millis(2500));
    logger.proc.signal(libc::SIGKILL);
    let _ = logger.wait(Duration::from_secs(5));
    // Controller and plant go on without it (safe overflow: nobody waits for a dead logger).
    std::thread::sleep(Duration::from_millis(1200));
    assert!(controller.child.is_some() && plant.child.is_some());
    plant.signal(libc::SIGTERM);
    ok(&plant.wait(Duration::from_secs(10)), "plant-sim after the logger died");
    ok(&controller.wait(Duration::from_secs(10)), "controller after the logger died");
    // The controller's timing did not change when the logger died: its wake-up latency in the
    // second after the kill vs the second before (p99; generous bounds for a noisy VM).
    let wake: Vec<f64> = csv_column(&trace, "wake_latency_ns").iter().map(|v| v.parse().unwrap()).collect();
    let n = wake.len();
    assert!(n > 2400, "{n} cycles");
    let p99 = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v[(v.len() as f64 * 0.99) as usize]
    };
    // ~2.5 s of cycles ran before the kill and ~1.2 s after it: [1.4 s, 2.4 s) is before, the
    // 900 cycles ending 0.1 s before the end are after. A controller that waited on the dead
    // logger would miss whole periods (>= 1 ms late); the VM's own noise moves the p99 by a few
    // hundred us between two seconds (CI, 2026-12-15: 42 us before, 235 us after), so the bound
    // is 3x the p99 before + 100 us, or half a period, whichever is larger.
    let (before, after) = (p99(&wake[1400..2400]), p99(&wake[n - 1000..n - 100]));
    let bound = (3.0 * before + 100_000.0).max(500_000.0);
    assert!(after <= bound, "wake-up p99 {after} ns after the logger died vs {before} ns before");

    let r = mcap_check(&format!("{dir}/flexjoint.mcap"), &["--recover"]);
    // ~2.5 s were recorded; the complete chunks hold all but the last, open one (16 KiB
    // uncompressed: ~20 ms of the four 1 kHz topics). The reader stops at that incomplete record.
    // The counts of two topics differ by at most the logger's last batch (it drains one topic
    // after the other, 2 ms at a time, more after a stall of its process: 47 seen under the suite's
    // load on this VM).
    let sensor = r["messages"]["/joint/sensor"].as_u64().unwrap_or(0);
    assert!(sensor > 2000, "{r:#}");
    assert_eq!(r["messages"]["/motor/command"].as_u64().map(|c| c.abs_diff(sensor) < 100), Some(true), "{r:#}");
    assert!(r["stopped_at"].as_str().is_some_and(|s| !s.is_empty()), "the file was cut: {r:#}");
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}

/// The time axis Foxglove plots (header stamps) and the record times: a 5 s lockstep run spans 5 s
/// of log time and its header stamps step by exactly one period; in real time the plant's samples
/// step by one period exactly (their stamps are the plant's tick grid) and the controller's by one
/// period at the median. Read with the official Python reader, the schema text alone decoding
/// every message (mcap_check.py also checks header stamp == publish_time for each).
#[test]
fn header_stamps_and_record_times_follow_the_samples_own_time() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("stamps");
    let lock = inst.path("lockstep");
    let o = flexjoint(&["launch", "--lockstep", "--instance", &inst.name, "--out", &lock, "--duration", "5"]);
    ok(&o, "lockstep launch");
    let c = mcap_check(&format!("{lock}/flexjoint.mcap"), &[]);
    let ch = &c["channels"];
    for (topic, span_ns) in [
        // 5001 samples: ticks 0 ..= 5000 (the last one is the SHUTDOWN sample).
        ("/joint/sensor", 5_000_000_000u64),
        ("/plant/truth", 5_000_000_000),
        // 5000 commands answer ticks 0 ..= 4999.
        ("/motor/command", 4_999_000_000),
        ("/controller/state", 4_999_000_000),
    ] {
        assert_eq!(ch[topic]["log_span_ns"].as_u64(), Some(span_ns), "{topic}: {:#}", ch[topic]);
        let steps = &ch[topic]["header_step_ns"];
        for k in ["min", "p50", "max"] {
            assert_eq!(steps[k].as_u64(), Some(1_000_000), "{topic} header step {k}: {steps}");
        }
    }
    let tb = &c["metadata"]["time_base"];
    assert_eq!(tb["mode"], "lockstep", "{tb:#}");
    assert_eq!(tb["period_ns"], "1000000", "{tb:#}");

    let rt = inst.path("realtime");
    let o = flexjoint(&["launch", "--instance", &inst.name, "--out", &rt, "--duration", "2"]);
    ran(&o, "real-time launch");
    let c = mcap_check(&format!("{rt}/flexjoint.mcap"), &[]);
    let ch = &c["channels"];
    for topic in ["/joint/sensor", "/plant/truth"] {
        let steps = &ch[topic]["header_step_ns"];
        assert_eq!(steps["p50"].as_u64(), Some(1_000_000), "{topic}: {steps}");
        assert_eq!(steps["min"].as_u64(), Some(1_000_000), "{topic}: the plant's grid, never closer: {steps}");
    }
    for topic in ["/motor/command", "/controller/state"] {
        let p50 = ch[topic]["header_step_ns"]["p50"].as_u64().unwrap();
        assert!(p50.abs_diff(1_000_000) < 20_000, "{topic}: header step p50 {p50} ns");
    }
    assert_eq!(c["metadata"]["time_base"]["mode"], "real-time");
    inst.assert_clean_after_run();
}

/// Issue #17 item 10: a logger started (or restarted) after the run began recorded from seq 2299
/// and reported 0 lost. The samples before its first one are counted as lost.
#[test]
fn a_logger_started_late_counts_the_samples_it_missed() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("late");
    let dir = inst.path("run");
    let common = ["--instance", &inst.name, "--duration", "3", "--out", &dir];
    let controller = Watched::spawn("controller", &[&["controller"][..], &common].concat());
    let plant = Watched::spawn("plant-sim", &[&["plant-sim"][..], &common].concat());
    plant.wait_for_line("scenario started", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(1000));
    let logger = Watched::spawn("logger", &[&["logger"][..], &common].concat());
    let (status, out, err) = logger.wait(Duration::from_secs(30));
    assert!(status.success(), "{out}\n{err}");
    let _ = (controller.wait(Duration::from_secs(30)), plant.wait(Duration::from_secs(30)));
    let r = read_json(&format!("{dir}/logger_report.json"));
    let s = &r["topics"]["/joint/sensor"];
    let first = s["first_seq"].as_u64().unwrap();
    assert!(first > 500, "{s:#}");
    assert_eq!(s["lost"].as_u64().unwrap(), first + s["gaps"].as_u64().unwrap(), "{s:#}");
    assert!(err.contains("samples lost"), "{err}");
    inst.assert_clean_after_run();
}
