//! `flexjoint launch` end to end: the real three processes, real iceoryx2, the real MCAP read back
//! by the official Python reader. Real-time runs are serialised (a lock) so they do not measure each
//! other; lockstep runs may overlap.

mod support;
use serde_json::Value;
use std::sync::Mutex;
use std::time::Duration;
use support::*;

static REALTIME: Mutex<()> = Mutex::new(());

fn launch_json(inst: &TestInstance, extra: &[&str]) -> (std::process::Output, Value) {
    let out = inst.path("run");
    let args = [&["launch", "--instance", &inst.name, "--out", &out, "--json"][..], extra].concat();
    let o = flexjoint(&args);
    let report: Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!(
            "launch --json is not JSON ({e}):\n{}\n{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )
    });
    (o, report)
}

/// Every sample the processes say they published is in the file, in order, without gaps; the
/// file describes itself (schemas, metadata, attachments).
fn assert_nothing_lost(inst: &TestInstance, report: &Value) {
    assert_eq!(report["mcap"].as_str(), Some(format!("{}/flexjoint.mcap", inst.path("run")).as_str()));
    let (check, samples) = assert_mcap_holds_every_published_sample(&inst.path("run"));
    let ch = &check["channels"];
    assert_eq!(ch["/log"]["schema"], "foxglove.Log");
    assert_eq!(ch["/joint/sensor"]["schema"], "flexjoint_msgs/msg/JointSensorSample");
    assert!(ch["/controller/state"]["fields"].as_array().unwrap().iter().any(|f| f == "d_hat_nm"));
    for m in ["run_config", "host", "rt_settings", "logger_stats"] {
        assert!(check["metadata"].get(m).is_some(), "metadata {m} missing: {:#}", check["metadata"]);
    }
    let attachments: Vec<&str> = check["attachments"].as_array().unwrap().iter().filter_map(|a| a.as_str()).collect();
    assert!(
        attachments.contains(&"controller_report.json") && attachments.contains(&"plant_report.json"),
        "{attachments:?}"
    );
    // The logger's own count agrees with the file.
    let logged = &report["logged"]["topics"];
    assert_eq!(logged["/joint/sensor"]["messages"].as_u64(), Some(samples));
}

fn assert_clean(inst: &TestInstance) {
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}

#[test]
fn lockstep_launch_logs_every_sample() {
    let inst = TestInstance::new("lls");
    let (o, report) = launch_json(&inst, &["--lockstep", "--duration", "2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(report["ok"], true);
    assert_eq!(report["mode"], "lockstep");
    assert_nothing_lost(&inst, &report);
    assert_clean(&inst);
}

#[test]
fn realtime_launch_runs_logs_and_reports() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("lrt");
    let (o, report) = launch_json(&inst, &["--duration", "2"]);
    ran(&o, "launch");
    assert_nothing_lost(&inst, &report);
    let t = &report["controller_timing"];
    // Every period, as a cycle or counted as missed (the host may stall the VM).
    assert!(t["cycles"].as_u64().unwrap() + t["missed_periods"].as_u64().unwrap() >= 1900, "{t:#}");
    assert!(t["wake_latency"]["p99_ns"].as_u64().unwrap() > 0);
    assert!(report["plant_timing"]["loop_delay"]["p50_ns"].as_u64().unwrap() > 0);
    assert!(report["hgrm_files"].as_array().unwrap().len() >= 5);
    // The refused-or-granted RT settings reached the Log panel.
    let check = mcap_check(report["mcap"].as_str().unwrap(), &[]);
    assert!(check["channels"]["/log"]["messages"].as_u64().unwrap() >= 4);
    assert_clean(&inst);
}

#[test]
fn the_json_report_has_its_documented_keys() {
    // docs/LAUNCH.md documents these keys; scripts rely on them.
    let inst = TestInstance::new("keys");
    let (o, report) = launch_json(&inst, &["--lockstep", "--duration", "1"]);
    assert!(o.status.success());
    for key in [
        "verdict",
        "ok",
        "failure",
        "mode",
        "period_s",
        "worst_wake",
        "longest_stall",
        "host_cpu",
        "control_mode",
        "scenario",
        "instance",
        "run_dir",
        "mcap",
        "processes",
        "controller_timing",
        "plant_timing",
        "metrics",
        "logged",
        "rt",
        "hgrm_files",
        "delay_margin_us",
        "logger_lost",
    ] {
        assert!(report.get(key).is_some(), "key {key} missing from {report:#}");
    }
    for key in ["verdict", "findings", "cause"] {
        assert!(report["verdict"].get(key).is_some(), "verdict.{key}");
    }
    for key in ["rms_e", "max_abs_e", "ss_err", "tone_amp", "rms_tau_m", "max_abs_tau_m", "samples"] {
        assert!(report["metrics"].get(key).is_some(), "metrics.{key}");
    }
    for key in ["wake_latency", "period", "exec", "sensor_age", "cycles", "commands", "missed_periods", "overruns"] {
        assert!(report["controller_timing"].get(key).is_some(), "controller_timing.{key}");
    }
    for key in ["count", "min_ns", "p50_ns", "p90_ns", "p99_ns", "p999_ns", "p9999_ns", "max_ns"] {
        assert!(report["controller_timing"]["wake_latency"].get(key).is_some(), "percentile key {key}");
    }
    for role in ["logger", "controller", "plant-sim"] {
        assert_eq!(report["processes"][role], "exit code 0");
    }
    assert_clean(&inst);
}

#[test]
fn killing_the_controller_fails_the_launch_naming_it_and_the_mcap_survives() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("kill");
    let out = inst.path("run");
    let launch = Watched::spawn("launch", &["launch", "--instance", &inst.name, "--out", &out, "--duration", "30"]);
    // Wait until the controller runs its loop.
    let ctrl_pid = wait_for_role(&inst.name, "controller");
    std::thread::sleep(Duration::from_millis(800));
    unsafe { libc::kill(ctrl_pid, libc::SIGKILL) };
    let (status, stdout, stderr) = launch.wait(Duration::from_secs(20));
    assert!(!status.success(), "launch must fail when the controller dies:\n{stdout}\n{stderr}");
    assert!(
        stderr.contains("controller failed: killed by signal 9 (SIGKILL)"),
        "the message must name the child and its status:\n{stderr}"
    );
    let check = mcap_check(&format!("{out}/flexjoint.mcap"), &[]);
    assert!(check["channels"]["/joint/sensor"]["messages"].as_u64().unwrap() > 500, "{check:#}");
    assert_clean(&inst);
}

/// Pid of the running process of `role` for this instance.
/// Wait until the plant of the run in `run_dir` started its scenario (every peer is connected then:
/// killing the logger earlier would race the plant's own wait for its subscribers).
fn wait_for_scenario(run_dir: &str) {
    let t = std::time::Instant::now();
    let log = format!("{run_dir}/plant-sim.log");
    while !std::fs::read_to_string(&log).is_ok_and(|l| l.contains("scenario started")) {
        assert!(t.elapsed() < Duration::from_secs(20), "the plant did not start its scenario: {log}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn two_instances_run_side_by_side_without_interfering() {
    let (a, b) = (TestInstance::new("twoA"), TestInstance::new("twoB"));
    let (ra, rb) = std::thread::scope(|s| {
        let ha = s.spawn(|| launch_json(&a, &["--lockstep", "--duration", "2"]));
        let hb = s.spawn(|| launch_json(&b, &["--lockstep", "--duration", "2", "--mode", "pd"]));
        (ha.join().unwrap(), hb.join().unwrap())
    });
    assert!(ra.0.status.success() && rb.0.status.success());
    assert_eq!(ra.1["control_mode"], "pd+dob");
    assert_eq!(rb.1["control_mode"], "pd");
    assert_nothing_lost(&a, &ra.1);
    assert_nothing_lost(&b, &rb.1);
    // Each stack ran its own scenario: different modes give different tracking.
    assert_ne!(ra.1["metrics"]["rms_e"], rb.1["metrics"]["rms_e"]);
    assert_clean(&a);
    assert_clean(&b);
}

#[test]
fn killing_the_launcher_leaves_no_child_running() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("orph");
    let out = inst.path("run");
    let launch = Proc::spawn("launch", &["launch", "--instance", &inst.name, "--out", &out, "--duration", "30"]);
    wait_for_role(&inst.name, "plant-sim");
    std::thread::sleep(Duration::from_millis(800)); // the scenario is running
    launch.signal(libc::SIGKILL);
    let _ = launch.wait(Duration::from_secs(5));
    // PR_SET_PDEATHSIG delivers SIGTERM to each child: they end their runs cleanly.
    assert_no_processes_left(&inst.name, Duration::from_secs(10));
    // The last of them removed the instance's files, the killed launcher's lock file too (issue
    // #25 item 10: it was left behind), before any clean-up of the test's.
    let lock = flexjoint_ipc::runtime_dir::lock_path(&inst.name).unwrap();
    let t = std::time::Instant::now();
    while lock.exists() && t.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(!lock.exists(), "the killed launcher's lock file {} is left", lock.display());
    let check = mcap_check(&format!("{out}/flexjoint.mcap"), &[]);
    assert!(check["channels"]["/joint/sensor"]["messages"].as_u64().unwrap() > 0);
    assert_clean(&inst);
}

#[test]
fn ctrl_c_stops_the_stack_cleanly_with_a_finished_file() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("int");
    let out = inst.path("run");
    let launch = Watched::spawn("launch", &["launch", "--instance", &inst.name, "--out", &out, "--duration", "30"]);
    wait_for_role(&inst.name, "plant-sim");
    std::thread::sleep(Duration::from_millis(800));
    launch.proc.signal(libc::SIGINT);
    let (status, stdout, stderr) = launch.wait(Duration::from_secs(20));
    // An interrupted run is not a successful run, but everything is stopped and finished.
    assert_eq!(status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(stderr.contains("interrupted by signal 2"), "{stderr}");
    assert!(stdout.contains("wake-up latency"), "the report is printed:\n{stdout}");
    assert!(stdout.contains("vs the loop's delay margin 858 us"), "worst loop delay next to the margin:\n{stdout}");
    let check = mcap_check(&format!("{out}/flexjoint.mcap"), &[]);
    assert!(check["channels"]["/motor/command"]["messages"].as_u64().unwrap() > 0);
    assert_clean(&inst);
}

#[test]
fn the_foxglove_layout_plots_fields_that_exist() {
    let inst = TestInstance::new("fox");
    let (o, report) = launch_json(&inst, &["--lockstep", "--duration", "1"]);
    assert!(o.status.success());
    let check = mcap_check(report["mcap"].as_str().unwrap(), &[]);
    let layout: Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/foxglove/flexjoint.json")).unwrap(),
    )
    .unwrap();
    let mut checked = 0;
    for (id, panel) in layout["configById"].as_object().unwrap() {
        for p in panel["paths"].as_array().into_iter().flatten() {
            let value = p["value"].as_str().unwrap();
            let (topic, field) = value.split_once('.').unwrap();
            // A per-joint field at the paper's one joint: `tau_nm[0]`.
            let (field, index) = field.split_once('[').unwrap_or((field, "0]"));
            assert_eq!(index, "0]", "{id}: {value} is past the one joint");
            let fields =
                check["channels"][topic]["fields"].as_array().unwrap_or_else(|| panic!("{id}: no channel {topic}"));
            assert!(fields.iter().any(|f| f == field), "{id}: {topic} has no field {field}");
            // Plotted on the samples' own time (the receive time is when the logger drained them).
            assert_eq!(p["timestampMethod"], "headerStamp", "{id}: {value}");
            assert!(fields.iter().any(|f| f == "header"), "{id}: {topic} carries no header stamp");
            checked += 1;
        }
        if let Some(topic) = panel["topicToRender"].as_str().or(panel["topicPath"].as_str()) {
            assert!(check["channels"].get(topic).is_some(), "{id}: no channel {topic}");
        }
    }
    assert!(checked >= 10, "{checked} plot paths checked");
    assert_clean(&inst);
}

#[test]
fn a_dead_logger_stops_the_stack_unless_told_to_keep_running() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    // Default: the logger's death ends the run, naming it.
    let inst = TestInstance::new("lgdef");
    let out = inst.path("run");
    let launch = Watched::spawn("launch", &["launch", "--instance", &inst.name, "--out", &out, "--duration", "30"]);
    let pid = wait_for_role(&inst.name, "logger");
    // The plant is started last: once its scenario runs, the whole stack does.
    wait_for_scenario(&out);
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let (status, _, stderr) = launch.wait(Duration::from_secs(20));
    assert!(!status.success());
    assert!(stderr.contains("logger failed: killed by signal 9 (SIGKILL)"), "{stderr}");
    assert_clean(&inst);

    // --keep-running-without-logger: the run completes, exit 0, the loss said and reported.
    let inst = TestInstance::new("lgkeep");
    let out = inst.path("run");
    let launch = Watched::spawn(
        "launch",
        &[
            "launch",
            "--instance",
            &inst.name,
            "--out",
            &out,
            "--duration",
            "4",
            "--json",
            "--keep-running-without-logger",
        ],
    );
    let pid = wait_for_role(&inst.name, "logger");
    wait_for_scenario(&out);
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let (status, stdout, stderr) = launch.wait(Duration::from_secs(30));
    // The subject is the dead logger, not the loop's timing: OK, or DEGRADED by a timing rule on
    // this VM (seen: loop delay p99.9 890 us against the 858 us margin), never FAILED.
    assert!(ran_to_end(&status, stderr.as_bytes()), "{stdout}\n{stderr}");
    assert!(stderr.contains("WITHOUT A LOG"), "{stderr}");
    let report: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(report["ok"], true);
    assert!(report["logger_lost"].as_str().unwrap().contains("killed by signal 9"), "{report:#}");
    assert_eq!(report["processes"]["logger"], "killed by signal 9 (SIGKILL)");
    // The control run went on to its end.
    let t = &report["controller_timing"];
    assert!(t["cycles"].as_u64().unwrap() + t["missed_periods"].as_u64().unwrap() >= 3900, "{report:#}");
    assert_eq!(report["processes"]["plant-sim"], "exit code 0");
    assert_clean(&inst);

    // Not in lockstep (a dead logger would block lossless delivery).
    let o = flexjoint(&["launch", "--lockstep", "--keep-running-without-logger", "--instance", &inst.name]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("real-time runs"));
}

/// Issue #17 item 7: a second launch into a used run directory overwrote the MCAP and attached the
/// old run's `.hgrm` files. It is refused (exit 2, nothing started) and the first run is kept.
#[test]
fn a_second_launch_into_a_used_run_directory_is_refused_and_the_first_run_is_kept() {
    let inst = TestInstance::new("reuse");
    let (o, report) = launch_json(&inst, &["--lockstep", "--duration", "0.5"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mcap = report["mcap"].as_str().unwrap().to_owned();
    let before = std::fs::read(&mcap).unwrap();
    let o =
        flexjoint(&["launch", "--lockstep", "--duration", "0.5", "--instance", &inst.name, "--out", &inst.path("run")]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("is not empty"), "{err}");
    // A logger started by hand into it never opens the file for writing either.
    let o = flexjoint(&["logger", "--instance", &inst.name, "--out", &inst.path("run")]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("flexjoint.mcap") && err.contains("exists"), "{err}");
    assert_eq!(std::fs::read(&mcap).unwrap(), before, "the first run's MCAP was touched");
    assert_clean(&inst);
}

/// Issue #17 item 7: two launches (different instances) into one `--out` both said OK and the
/// MCAP was corrupt. One runs, the other is refused; the file is whole.
#[test]
fn two_launches_into_one_run_directory_never_share_a_file() {
    let (a, b) = (TestInstance::new("shareA"), TestInstance::new("shareB"));
    let out = a.path("run");
    let spawn = |inst: &TestInstance| {
        Proc::spawn("launch", &["launch", "--lockstep", "--duration", "2", "--instance", &inst.name, "--out", &out])
    };
    let (pa, pb) = (spawn(&a), spawn(&b));
    let (oa, ob) = (pa.wait(Duration::from_secs(120)), pb.wait(Duration::from_secs(120)));
    let codes = [oa.status.code(), ob.status.code()];
    let errs = [String::from_utf8_lossy(&oa.stderr), String::from_utf8_lossy(&ob.stderr)];
    assert!(codes.contains(&Some(0)) && codes.contains(&Some(2)), "{codes:?}\n{}\n---\n{}", errs[0], errs[1]);
    let refused = &errs[codes.iter().position(|c| *c == Some(2)).unwrap()];
    assert!(refused.contains("run directory"), "{refused}");
    assert_mcap_holds_every_published_sample(&out);
    assert_clean(&a);
    assert_clean(&b);
}

/// Issue #17 item 10: a logger stopped for 2 s loses ~1000 samples per channel; launch said OK,
/// exit 0, and the "samples lost" warnings never reached `/log`. Now the run fails naming the
/// loss, and the file's `/log` says it too.
#[test]
fn a_logger_that_falls_behind_fails_the_launch_and_says_so_in_its_log() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("lglag");
    let out = inst.path("run");
    let launch =
        Watched::spawn("launch", &["launch", "--instance", &inst.name, "--out", &out, "--duration", "5", "--json"]);
    let pid = wait_for_role(&inst.name, "logger");
    wait_for_role(&inst.name, "plant-sim");
    std::thread::sleep(Duration::from_millis(1000));
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_millis(2000));
    unsafe { libc::kill(pid, libc::SIGCONT) };
    let (status, stdout, stderr) = launch.wait(Duration::from_secs(60));
    assert_eq!(status.code(), Some(1), "{stdout}\n{stderr}");
    let report: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(report["ok"], false);
    let failure = report["failure"].as_str().unwrap();
    assert!(failure.contains("the logger lost samples") && failure.contains("/joint/sensor"), "{failure}");
    let lost = report["logged"]["topics"]["/joint/sensor"]["lost"].as_u64().unwrap();
    assert!(lost >= 500, "{report:#}");
    let check = mcap_check(&format!("{out}/flexjoint.mcap"), &["--series", "/log.message"]);
    let log: Vec<&str> =
        check["series"]["/log.message"].as_array().unwrap().iter().filter_map(|m| m.as_str()).collect();
    assert!(log.iter().any(|m| m.contains("/joint/sensor") && m.contains("samples lost")), "{log:?}");
    assert_clean(&inst);
}

/// Issue #17 item 13: a 100 kHz period validates, but a real-time run of it said "result: OK" with
/// 74 % of its periods missed. It is warned about at load, and (issue #30) the verdict names the
/// missed periods, and the samples the logger could not keep at 100 kHz: FAILED, the worst first.
#[test]
fn a_run_that_misses_most_of_its_periods_is_not_ok_and_was_warned_about() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("fast");
    let cfg = inst.path("fast.toml");
    std::fs::write(&cfg, "[timing]\nperiod_s = 1e-5\ncontroller_phase_offset_s = 2e-6\nsensor_wait_s = 3e-6\n[plant]\nintegration_step_s = 1e-6\n").unwrap();
    let o = flexjoint(&["config", "check", &cfg]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("WARNING: timing.period_s = 0.00001 s (100 kHz)"));
    // At 100 kHz on a loaded 2-vCPU machine the stack may not even start (the plant times out
    // waiting for the controller: a `process` finding and no loop to judge): then again, at
    // most three times; a run that ran is judged.
    let mut attempt = 0;
    let (o, report) = loop {
        attempt += 1;
        let _ = std::fs::remove_dir_all(inst.path("run"));
        let (o, report) = launch_json(&inst, &["--config", &cfg, "--duration", "1"]);
        if finding(&report["verdict"], "process").is_none() || attempt == 3 {
            break (o, report);
        }
        eprintln!("attempt {attempt}: the 100 kHz stack did not run: {:#}", report["verdict"]);
    };
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("WARNING: timing.period_s"), "{err}");
    let v = &report["verdict"];
    let missed = finding(v, "missed_periods").unwrap_or_else(|| panic!("{v:#}"));
    assert!(missed["reason"].as_str().unwrap().contains("more than 1.0 %"), "{missed:#}");
    assert_eq!(missed["verdict"], "DEGRADED");
    // The logger keeps 100 kHz only on a fast machine: with samples lost the run is FAILED.
    let code = if finding(v, "record").is_some() { 1 } else { DEGRADED };
    assert_eq!(o.status.code(), Some(code), "{err}\n{v:#}");
    assert!(err.contains(&format!("flexjoint launch: {}: ", v["verdict"].as_str().unwrap())), "{err}");
    assert_clean(&inst);
}

/// The finding of `rule` in a judgement, if the rule was broken.
fn finding<'a>(verdict: &'a Value, rule: &str) -> Option<&'a Value> {
    verdict["findings"].as_array().unwrap().iter().find(|f| f["rule"] == rule)
}

/// The rules a judgement names, in its order.
fn rules(verdict: &Value) -> Vec<String> {
    verdict["findings"].as_array().unwrap().iter().map(|f| f["rule"].as_str().unwrap().to_owned()).collect()
}

/// `flexjoint report RUN --json` of a run directory.
fn report_json(dir: &str) -> Value {
    let o = flexjoint(&["report", dir, "--json"]);
    ok(&o, "report");
    serde_json::from_slice(&o.stdout).unwrap()
}

/// Issue #30: a clean lockstep run is OK (exit 0, no finding), the file records that verdict, and
/// `report` recomputes it from the file alone.
#[test]
fn a_clean_lockstep_run_is_ok_in_the_launch_report_the_file_and_report() {
    let inst = TestInstance::new("vok");
    let (o, report) = launch_json(&inst, &["--lockstep", "--duration", "2"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(report["verdict"]["verdict"], "OK", "{report:#}");
    assert!(rules(&report["verdict"]).is_empty(), "{report:#}");
    let file = report_json(&inst.path("run"));
    assert_eq!(file["verdict"]["verdict"], "OK", "{:#}", file["verdict"]);
    assert_eq!(file["recorded_verdict"], "OK");
    let o = flexjoint(&["report", &inst.path("run")]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("result: OK\n"));
    assert_clean(&inst);
}

/// Issue #30: a motor at its torque limit for more than 1 % of the commands makes even a lockstep
/// run DEGRADED (the loop was not the linear one the analysis and the gains assume).
#[test]
fn a_run_saturating_its_motor_is_degraded_by_the_saturation_rule() {
    let inst = TestInstance::new("vsat");
    let cfg = inst.path("weak.toml");
    // The 2 Nm step on the paper's joint needs about 35 Nm rms of motor torque (rms_tau_m).
    std::fs::write(&cfg, "[controller]\nmotor_torque_limit_nm = 20.0\n").unwrap();
    let (o, report) = launch_json(&inst, &["--lockstep", "--duration", "2", "--config", &cfg]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(DEGRADED), "{err}\n{report:#}");
    assert!(rules(&report["verdict"]).contains(&"saturation".to_owned()), "{report:#}");
    assert!(err.contains("DEGRADED: ") && err.contains("saturation: a motor was at its torque limit"), "{err}");
    let file = report_json(&inst.path("run"));
    assert_eq!(file["verdict"]["verdict"], "DEGRADED");
    assert_eq!(rules(&file["verdict"]), rules(&report["verdict"]));
    assert_clean(&inst);
}

/// A 2 s real-time launch whose `role` process is stopped (SIGSTOP) for `ms` milliseconds 1.2 s
/// in (into the run: the loop runs), then let go on: its output and `--json` report.
fn stalled_run(inst: &TestInstance, role: &str, ms: u64) -> (std::process::Output, Value) {
    let out = inst.path("run");
    let launch =
        Proc::spawn("launch", &["launch", "--instance", &inst.name, "--out", &out, "--duration", "2", "--json"]);
    let pid = wait_for_role(&inst.name, role);
    std::thread::sleep(Duration::from_millis(1200));
    // SAFETY: signals to a child process of this test's launch.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_millis(ms));
    unsafe { libc::kill(pid, libc::SIGCONT) };
    let o = launch.wait(Duration::from_secs(60));
    let report: Value = serde_json::from_slice(&o.stdout).unwrap();
    (o, report)
}

/// Issue #30: the controller stopped for 60 ms in a 2 s real-time run (what a hypervisor does to a
/// vCPU) is DEGRADED by the missed-periods, stall and watchdog rules, each naming its figures; the
/// cause names the host's figures (read from the real /proc/stat) and the worst wake-up; the file
/// and `report` say the same.
#[test]
fn a_stalled_controller_degrades_the_run_naming_each_rule_and_the_cause() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("vstall");
    let out = inst.path("run");
    let (o, report) = stalled_run(&inst, "controller", 60);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(DEGRADED), "{err}\n{:#}", report["verdict"]);
    let v = &report["verdict"];
    for rule in ["missed_periods", "stall", "watchdog"] {
        assert!(finding(v, rule).is_some(), "{rule} not broken: {v:#}");
    }
    let stall = finding(v, "stall").unwrap()["reason"].as_str().unwrap();
    assert!(stall.contains("the loop stood still") && stall.contains("command watchdog (5.0 ms)"), "{stall}");
    let cause = v["cause"].as_str().expect("a cause for the timing rules");
    assert!(cause.contains("worst wake-up") && cause.contains("CPU"), "{cause}");
    // The stall's size and time, and the host's CPUs, from the real /proc/stat.
    let longest = &report["longest_stall"];
    assert!(longest["size"].as_u64().unwrap() >= 50, "{longest:#}");
    let at = longest["at_s"].as_f64().unwrap();
    assert!((0.5..1.9).contains(&at), "the stall began at t = {at} s: {longest:#}");
    let host = report["host_cpu"].as_array().unwrap();
    assert!(!host.is_empty(), "{report:#}");
    for c in host {
        let (steal, idle) = (c["steal_pct"].as_f64().unwrap(), c["idle_pct"].as_f64().unwrap());
        assert!((0.0..=100.0).contains(&steal) && (0.0..=100.0).contains(&idle) && steal + idle <= 100.0, "{c:#}");
    }
    let file = report_json(&out);
    assert_eq!(file["verdict"]["verdict"], "DEGRADED");
    assert_eq!(rules(&file["verdict"]), rules(v), "report recomputes the launch's verdict");
    assert_eq!(file["recorded_verdict"], "DEGRADED");
    let text = String::from_utf8_lossy(&flexjoint(&["report", &out]).stdout).into_owned();
    assert!(text.contains("result: DEGRADED") && text.contains("longest stall: "), "{text}");
    assert_clean(&inst);
}

/// Issue #30: the controller's phase offset set to 0.85 ms puts the loop delay (sensor stamp ->
/// command applied, ~0.92 ms) past the loop's delay margin (858 us, `flexjoint analyze`): DEGRADED
/// by `loop_delay`, and the loop, unstable as the analysis predicts, by `saturation` and by
/// `tracking` (rms e several times simulate's, which applies each command at once).
#[test]
fn a_loop_delay_beyond_the_delay_margin_degrades_the_run_and_its_tracking() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("vdelay");
    let cfg = inst.path("late.toml");
    std::fs::write(&cfg, "[timing]\ncontroller_phase_offset_s = 0.00085\nsensor_wait_s = 0.00004\n").unwrap();
    let (o, report) = launch_json(&inst, &["--config", &cfg, "--duration", "2"]);
    let v = &report["verdict"];
    assert_eq!(o.status.code(), Some(DEGRADED), "{}\n{v:#}", String::from_utf8_lossy(&o.stderr));
    let delay = finding(v, "loop_delay").unwrap_or_else(|| panic!("{v:#}"));
    assert!(delay["reason"].as_str().unwrap().contains("exceeds the loop's delay margin 858 us"), "{delay:#}");
    let tracking = finding(v, "tracking").unwrap_or_else(|| panic!("{v:#}"));
    assert!(tracking["reason"].as_str().unwrap().contains("in simulate for the same config"), "{tracking:#}");
    assert!(report["plant_timing"]["loop_delay"]["p50_ns"].as_f64().unwrap() > 858e3, "{report:#}");
    assert_clean(&inst);
}

/// Issue #30: the plant stopped for 40 ms: the controller's sensor goes stale (5 ms) and it
/// commands zero torque: DEGRADED by the stale-sensor rule.
#[test]
fn a_stalled_plant_degrades_the_run_by_the_stale_sensor_rule() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("vstale");
    let (o, report) = stalled_run(&inst, "plant-sim", 40);
    assert_eq!(o.status.code(), Some(DEGRADED), "{}\n{:#}", String::from_utf8_lossy(&o.stderr), report["verdict"]);
    let stale = finding(&report["verdict"], "stale_sensor").unwrap_or_else(|| panic!("{:#}", report["verdict"]));
    assert!(stale["reason"].as_str().unwrap().contains("commanded zero torque on a stale sensor"), "{stale:#}");
    assert_clean(&inst);
}
