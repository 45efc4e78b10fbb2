//! `flexjoint report` on real recorded runs, and on files that are cut short, garbage or mutated.

mod support;
use serde_json::Value;
use support::*;

fn lockstep_run(inst: &TestInstance, mode: &str, scenario: &str) -> String {
    let out = inst.path("run");
    let o = flexjoint(&[
        "launch",
        "--lockstep",
        "--instance",
        &inst.name,
        "--out",
        &out,
        "--duration",
        "2",
        "--mode",
        mode,
        "--scenario",
        scenario,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    format!("{out}/flexjoint.mcap")
}

#[test]
fn report_of_a_lockstep_run_gives_the_metrics_of_simulate() {
    for (mode, scenario) in [("pd", "step"), ("pd+dob", "tracking")] {
        let inst = TestInstance::new("rep");
        let mcap = lockstep_run(&inst, mode, scenario);
        let o = flexjoint(&["report", &mcap, "--json"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let r: Value = serde_json::from_slice(&o.stdout).unwrap();
        let s = flexjoint(&["simulate", "--mode", mode, "--scenario", scenario, "--duration", "2", "--json"]);
        let s: Value = serde_json::from_slice(&s.stdout).unwrap();
        for key in ["rms_e", "max_abs_e", "tone_amp", "rms_tau_m", "max_abs_tau_m"] {
            let (a, b) = (r["metrics"][key].as_f64().unwrap(), s[key].as_f64().unwrap());
            assert!((a - b).abs() <= 1e-12 * b.abs(), "{mode}/{scenario} {key}: report {a} vs simulate {b}");
        }
        assert_eq!(r["metrics"]["samples"], s["samples"]);
        assert_eq!(r["channels"]["/joint/sensor"]["gaps"], 0);
        assert_eq!(r["channels"]["/controller/state"]["messages"], 2000);
        // The text form works on the run directory too.
        let o = flexjoint(&["report", &inst.path("run")]);
        assert!(o.status.success() && String::from_utf8_lossy(&o.stdout).contains("tracking over"));
        inst.assert_clean_after_run();
    }
}

#[test]
fn report_plot_draws_a_lockstep_run_and_says_why_there_is_no_latency_histogram() {
    let inst = TestInstance::new("plot");
    let mcap = lockstep_run(&inst, "pd+dob", "tracking");
    let dir = inst.path("plots");
    let o = flexjoint(&["report", &mcap, "--plot", &dir]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    // Every control sample of the file is plotted (2 s at 1 kHz).
    assert_eq!(number_after(&err, "plotted "), 2000, "{err}");
    for f in ["tau_d_vs_tau.png", "d_hat_vs_disturbance.png", "tau_m.png"] {
        assert_eq!(png_size(&format!("{dir}/{f}")), (900, 40 + 2 * 320), "{f}");
    }
    assert!(err.contains("no wake-up latencies in this run (lockstep)"), "{err}");
    assert!(!std::path::Path::new(&format!("{dir}/wake_latency.png")).exists());
    // A plot directory that cannot be created is a clear error.
    let o = flexjoint(&["report", &mcap, "--plot", "/proc/no/such/dir"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot create /proc/no/such/dir"));
    inst.assert_clean_after_run();
}

#[test]
fn truncated_garbage_and_missing_files_fail_with_a_clear_message() {
    let inst = TestInstance::new("bad");
    let mcap = lockstep_run(&inst, "pd", "step");
    let bytes = std::fs::read(&mcap).unwrap();
    let cut = inst.path("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let garbage = inst.path("garbage.mcap");
    std::fs::write(&garbage, b"this is not an mcap file at all").unwrap();
    let empty = inst.path("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    for (file, needle) in [
        (cut.as_str(), "cut short"),
        (garbage.as_str(), "not an MCAP file"),
        (empty.as_str(), "not an MCAP file"),
        ("/nonexistent/run.mcap", "cannot read"),
    ] {
        let o = flexjoint(&["report", file]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{file}: {err}");
        assert!(err.contains(needle), "{file}: {err}");
        assert!(!err.contains("panicked"), "{file}: {err}");
    }
    inst.assert_clean_after_run();
}

/// Issue #17 item 12: `report /dev/zero` read forever; a run still being written was called
/// "cut short (crashed logger?)".
#[test]
fn a_device_or_a_file_being_written_is_refused_saying_which() {
    let p = Proc::spawn("report", &["report", "/dev/zero"]);
    let o = p.wait(std::time::Duration::from_secs(20));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("not a regular file"), "{err}");

    let inst = TestInstance::new("writing");
    let dir = inst.path("run");
    let logger = Watched::spawn("logger", &["logger", "--instance", &inst.name, "--out", &dir, "--until-signal"]);
    logger.wait_for_line("recording instance", std::time::Duration::from_secs(20));
    let o = flexjoint(&["report", &dir]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("still being written"), "{err}");
    logger.proc.signal(libc::SIGTERM);
    let (status, _, err) = logger.wait(std::time::Duration::from_secs(20));
    assert!(status.success(), "{err}");
    // Finished: no longer "being written".
    let o = flexjoint(&["report", &dir]);
    assert!(!String::from_utf8_lossy(&o.stderr).contains("still being written"));
    inst.assert_clean_after_run();
}

#[test]
fn mutated_files_never_panic_the_reader() {
    // Mutation fuzzing of the report reader: bit flips, zeroed spans and cuts anywhere in a real
    // recorded file. Every case must return Ok or a ReadError (deterministic seed).
    let inst = TestInstance::new("fuzz");
    let mcap = lockstep_run(&inst, "pd", "step");
    let original = std::fs::read(&mcap).unwrap();
    let path = std::path::PathBuf::from(inst.path("mutant.mcap"));
    let mut x: u64 = 0x1234_5678;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let (mut ok, mut rejected) = (0, 0);
    for case in 0..1500 {
        let mut b = original.clone();
        match case % 3 {
            0 => {
                for _ in 0..1 + next() % 8 {
                    let i = (next() % b.len() as u64) as usize;
                    b[i] ^= 1 << (next() % 8);
                }
            }
            1 => {
                let i = (next() % b.len() as u64) as usize;
                let n = ((next() % 64) as usize).min(b.len() - i);
                b[i..i + n].fill(0);
            }
            _ => b.truncate((next() % b.len() as u64) as usize),
        }
        std::fs::write(&path, &b).unwrap();
        match std::panic::catch_unwind(|| flexjoint_logger::reader::read_run(&path)) {
            Ok(Ok(_)) => ok += 1,
            Ok(Err(_)) => rejected += 1,
            Err(_) => panic!("case {case} panicked the reader"),
        }
    }
    assert!(rejected > 250, "ok {ok}, rejected {rejected}");
    inst.assert_clean_after_run();
}

/// Issue #25 item 4: a file with one message that does not decode (a forged sample recorded by an
/// older remote logger, rewritten here with the official Python mcap writer: every record of a
/// real run copied, one `/joint/sensor` payload replaced) is read, and the report names that
/// message instead of refusing the whole file.
#[test]
fn a_file_with_one_undecodable_message_is_read_and_the_message_named() {
    let inst = TestInstance::new("undec");
    let mcap = lockstep_run(&inst, "pd", "step");
    let bad = inst.path("one-bad.mcap");
    let script = r#"
import sys
from mcap.reader import make_reader
from mcap.writer import Writer
src, dst = sys.argv[1], sys.argv[2]
r = make_reader(open(src, "rb"))
w = Writer(open(dst, "wb"))
w.start(profile=r.get_header().profile, library="test")
schemas, channels, n = {}, {}, 0
for schema, channel, m in r.iter_messages(log_time_order=False):
    if schema.id not in schemas:
        schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
    if channel.id not in channels:
        channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata)
    data = m.data
    if channel.topic == "/joint/sensor":
        if n == 100:
            data = b"forged, not CDR"
        n += 1
    w.add_message(channels[channel.id], m.log_time, data, m.publish_time, m.sequence)
for md in r.iter_metadata():
    w.add_metadata(md.name, md.metadata)
for a in r.iter_attachments():
    w.add_attachment(a.log_time, a.create_time, a.name, a.media_type, a.data)
w.finish()
"#;
    let o = std::process::Command::new(mcap_python()).args(["-c", script, &mcap, &bad]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = flexjoint(&["report", &bad, "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["channels"]["/joint/sensor"]["undecodable"], 1, "{:#}", r["channels"]);
    let o = flexjoint(&["report", &mcap, "--json"]);
    let original: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["channels"]["/joint/sensor"]["messages"], original["channels"]["/joint/sensor"]["messages"]);
    assert_eq!(original["channels"]["/joint/sensor"]["undecodable"], 0);
    let u = &r["undecodable"][0];
    assert_eq!((u["topic"].as_str(), u["index"].as_u64()), (Some("/joint/sensor"), Some(100)), "{u:#}");
    // The rest of the run is read: the controller's states are all there.
    assert_eq!(r["channels"]["/controller/state"]["messages"], 2000);
    let text = flexjoint(&["report", &bad]);
    let out = String::from_utf8_lossy(&text.stdout);
    assert!(out.contains("1 message(s) do not decode") && out.contains("/joint/sensor message 100"), "{out}");
    inst.assert_clean_after_run();
}
