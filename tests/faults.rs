//! Faults, end to end: real processes, the fault injected, the outcome asserted from the reports
//! and the recorded MCAP. Real-time tests run one at a time (a lock).

mod support;
use serde_json::Value;
use std::sync::Mutex;
use std::time::Duration;
use support::*;

static REALTIME: Mutex<()> = Mutex::new(());

const WATCHDOG_BIT: u64 = 1; // sensor_status::WATCHDOG_SAFE_TORQUE
const SAFETY_STOP_BIT: u64 = 2; // sensor_status::SAFETY_STOP
const STALE_FLAG: u64 = 4; // command_flags::STALE_SENSOR

fn series(check: &Value, name: &str) -> Vec<f64> {
    check["series"][name]
        .as_array()
        .unwrap_or_else(|| panic!("no series {name}"))
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

/// Logger, plant and controller started by hand for `inst` (logger first, the plant waits for both).
fn start_stack(inst: &TestInstance, duration: &str, extra: &[&str]) -> (Watched, Watched, Watched) {
    let dir = inst.path("run");
    let common = [&["--instance", &inst.name, "--duration", duration][..], extra].concat();
    let logger = Watched::spawn("logger", &[&["logger", "--out", &dir][..], &common].concat());
    logger.wait_for_line("recording instance", Duration::from_secs(20));
    let controller = Watched::spawn("controller", &[&["controller", "--out", &dir][..], &common].concat());
    let plant =
        Watched::spawn("plant-sim", &[&["plant-sim", "--out", &dir, "--wait-subscribers", "2"][..], &common].concat());
    plant.wait_for_line("scenario started", Duration::from_secs(20));
    (logger, controller, plant)
}

/// Controller and plant started by hand for `inst` (no logger), reports in the returned directory.
fn start_pair(inst: &TestInstance, duration: &str) -> (String, Watched, Watched) {
    let dir = inst.path("run");
    let common = ["--instance", &inst.name, "--duration", duration, "--out", &dir];
    let controller = Watched::spawn("controller", &[&["controller"][..], &common].concat());
    let plant = Watched::spawn("plant-sim", &[&["plant-sim"][..], &common].concat());
    plant.wait_for_line("scenario started", Duration::from_secs(20));
    (dir, controller, plant)
}

fn finished(w: Watched, what: &str) {
    let (status, out, err) = w.wait(Duration::from_secs(30));
    assert!(status.success(), "{what}: {status:?}\n{out}\n{err}");
}

#[test]
fn a_stalled_controller_trips_the_plant_watchdog_within_its_bound_and_recovers() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("stall");
    let (logger, controller, plant) = start_stack(&inst, "4", &[]);
    std::thread::sleep(Duration::from_millis(1500));
    controller.proc.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(300));
    controller.proc.signal(libc::SIGCONT);
    finished(plant, "plant-sim");
    finished(controller, "controller");
    finished(logger, "logger");

    let plant_report = read_json(&inst.path("run/plant_report.json"));
    // The stall's trip, plus any short one of a host stall of either process (docs/FAULTS.md,
    // "why the watchdog default stays 5 ms").
    assert!(plant_report["watchdog_trips"].as_u64().unwrap() >= 1, "{plant_report:#}");
    let check = mcap_check(
        &inst.path("run/flexjoint.mcap"),
        &[
            "--series",
            "/plant/truth.stamp_ns,/plant/truth.status,/plant/truth.tau_m_applied_nm[0],/motor/command.stamp_ns",
        ],
    );
    let (stamp, status, applied) = (
        series(&check, "/plant/truth.stamp_ns"),
        series(&check, "/plant/truth.status"),
        series(&check, "/plant/truth.tau_m_applied_nm[0]"),
    );
    let flagged: Vec<usize> = (0..status.len()).filter(|&i| status[i] as u64 & WATCHDOG_BIT != 0).collect();
    assert!(flagged.iter().all(|&i| applied[i] == 0.0), "every flagged sample has zero applied torque");
    // The stall: the longest run of consecutive flagged samples.
    let (mut run_start, mut best) = (0, (0, 0));
    for (n, &i) in flagged.iter().enumerate() {
        if n == 0 || flagged[n - 1] + 1 != i {
            run_start = i;
        }
        if i + 1 - run_start > best.1 {
            best = (run_start, i + 1 - run_start);
        }
    }
    assert!(best.1 > 250, "~300 ms of flagged samples in a row: {}", best.1);
    // Detection bound: the first flagged sample comes at most watchdog (5 ms) + one period after
    // the last command sent before the stall.
    let first = stamp[best.0];
    let last_cmd = series(&check, "/motor/command.stamp_ns").into_iter().filter(|&t| t < first).fold(0.0, f64::max);
    let latency_ms = (first - last_cmd) / 1e6;
    assert!(latency_ms <= 5.0 + 1.0 + 0.5, "watchdog reacted {latency_ms} ms after the last command");
    // Recovered: the last second is (all but short host-stall blips) unflagged, torque applied again.
    let tail = &status[status.len() - 1000..status.len() - 1];
    assert!(tail.iter().filter(|&&s| s as u64 & WATCHDOG_BIT != 0).count() < 50);
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}

#[test]
fn a_killed_controller_restarted_by_hand_resumes_bumplessly_on_the_running_plant() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("restart");
    let (logger, first, plant) = start_stack(&inst, "5", &[]);
    std::thread::sleep(Duration::from_millis(1500));
    first.proc.signal(libc::SIGKILL);
    let _ = first.wait(Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(300));
    let trace = inst.path("restart_trace.csv");
    let second =
        Watched::spawn("controller", &["controller", "--instance", &inst.name, "--duration", "5", "--trace", &trace]);
    second.wait_for_line("loop thread tid", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(300));
    // The restart removed the dead controller's iceoryx2 resources.
    let census = flexjoint_ipc::services::Instance::new(&inst.name).unwrap().node_census().unwrap();
    assert_eq!(census.1, 0, "dead nodes left after the restart: {census:?}");
    finished(plant, "plant-sim");
    finished(second, "restarted controller");
    finished(logger, "logger");

    let plant_report = read_json(&inst.path("run/plant_report.json"));
    assert!(plant_report["watchdog_trips"].as_u64().unwrap() >= 1, "{plant_report:#}");
    // Bumpless: the DOB starts at its steady estimate for the held zero torque, d_hat = (an/b) tau,
    // so d_hat has no start transient (a cold start would begin at 0.32 tau and ramp for ~50 ms).
    let col = |name: &str| -> Vec<f64> { csv_column(&trace, name).iter().map(|v| v.parse().unwrap()).collect() };
    let (d_hat, tau, tau_m) = (col("d_hat_nm"), col("tau_nm"), col("tau_m_nm"));
    let an_over_b = 570_316.666_666_666_7 / 95_000.0;
    assert!(
        (d_hat[0] - an_over_b * tau[0]).abs() < 1e-6 * (1.0 + d_hat[0].abs()),
        "first d_hat {} vs (an/b) tau = {}",
        d_hat[0],
        an_over_b * tau[0]
    );
    // And the next estimate moves from that steady state exactly as the discrete DOB does: by its
    // feedthrough of the torque's change and its response to the first command. (The joint rings at
    // its 114 Hz torsional mode under the watchdog's zero torque, several Nm per period: d_hat
    // follows tau, as it must.)
    let cfg = flexjoint_common::config::Config::default();
    let nominal = flexjoint_controller::NominalPlant::new(&cfg.joint, cfg.controller.nominal_link_inertia_kgm2);
    let c = &cfg.controller;
    let m = flexjoint_controller::DisturbanceObserver::new(
        nominal,
        c.q_filter_time_constant_s,
        cfg.timing.period_s,
        c.discretisation,
    )
    .matrices();
    let from_command = (m.cd * m.bd.column(1))[(0, 0)];
    let predicted = d_hat[0] + m.d_tau * (tau[1] - tau[0]) + from_command * tau_m[0];
    assert!(
        (d_hat[1] - predicted).abs() < 1e-6 * (1.0 + d_hat[1].abs()),
        "second d_hat {} vs {predicted} from the steady state (tau {} -> {}, first command {})",
        d_hat[1],
        tau[0],
        tau[1],
        tau_m[0]
    );
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}

#[test]
fn a_stalled_plant_makes_the_controller_command_zero_and_a_dead_one_ends_it() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("pstall");
    let common = ["--instance", &inst.name, "--duration", "30"];
    let dir = inst.path("run");
    let trace = inst.path("trace.csv");
    let controller =
        Watched::spawn("controller", &[&["controller", "--out", &dir, "--trace", &trace][..], &common].concat());
    let plant = Watched::spawn("plant-sim", &[&["plant-sim"][..], &common].concat());
    plant.wait_for_line("scenario started", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(1000));
    plant.proc.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(200));
    plant.proc.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(500));
    plant.proc.signal(libc::SIGKILL);
    let _ = plant.wait(Duration::from_secs(5));
    let (status, out, err) = controller.wait(Duration::from_secs(10));
    assert!(!status.success(), "a controller whose plant vanished must fail: {out}\n{err}");
    assert!(err.contains("plant silent"), "{err}");
    let flags = csv_column(&trace, "flags");
    let stale = flags.iter().filter(|f| f.parse::<u64>().unwrap() & STALE_FLAG != 0).count();
    // 200 ms stall - 5 ms timeout: ~195 zero commands; then 1 s more after the kill.
    assert!(stale > 150, "{stale} stale-sensor cycles");
    let tau_m = csv_column(&trace, "tau_m_nm");
    assert!(
        flags.iter().zip(&tau_m).all(|(f, t)| f.parse::<u64>().unwrap() & STALE_FLAG == 0 || t == "0.0"),
        "every stale cycle commands exactly zero"
    );
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
}

/// Issue #17 item 1: the plant process stalled (SIGSTOP) for 500 ms used to hold the last torque
/// through the stall (-43 Nm for 503 ms: motor at -5196 rad/s, safety stop). The simulated drive's
/// watchdog acts in simulated time: zero torque from the last command + 5 ms.
#[test]
fn a_stalled_plant_applies_zero_torque_from_its_last_command_plus_the_watchdog_bound() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("pwd");
    let (logger, controller, plant) = start_stack(&inst, "4", &[]);
    std::thread::sleep(Duration::from_millis(1500));
    plant.proc.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(500));
    plant.proc.signal(libc::SIGCONT);
    let (status, _, plant_err) = plant.wait(Duration::from_secs(30));
    assert!(status.success(), "plant-sim (a safety stop would fail it): {status:?}\n{plant_err}");
    finished(controller, "controller");
    finished(logger, "logger");
    let p = read_json(&inst.path("run/plant_report.json"));
    // (Short trips in an undisturbed run are possible on a loaded VM: issue #17 item 14.)
    assert!(p["watchdog_trips"].as_u64().unwrap() >= 1, "{p:#}");
    let stamp = series(
        &mcap_check(&inst.path("run/flexjoint.mcap"), &["--series", "/plant/truth.stamp_ns"]),
        "/plant/truth.stamp_ns",
    );
    let gap_ms = (1..stamp.len()).map(|i| (stamp[i] - stamp[i - 1]) / 1e6).fold(0.0, f64::max);
    assert!(gap_ms > 300.0, "no stall in the record: longest gap {gap_ms} ms");
    // Zero torque for all of the stall but the first 5 ms (+ the last command's 0.2 ms after its
    // sample, + up to one period until the first sample after it).
    let safe_ms = p["longest_watchdog_safe_torque_ms"].as_f64().unwrap();
    assert!(safe_ms > 0.0, "no watchdog interval reported: {p:#}\n{plant_err}");
    // held = watchdog + (last command − last sample) + (first sample − resuming command): the
    // last sample before the stall may be one the controller never answered (−1 period + φ) and
    // the first after it comes φ + a wake-up before the command that clears the watchdog, so the
    // lower bound is 5 ms − one period − 0.5 ms of wake-ups (3.93 ms seen with φ = 125 µs).
    let held_ms = gap_ms - safe_ms;
    assert!((3.5..=7.5).contains(&held_ms), "old torque held {held_ms} ms of a {gap_ms} ms stall (bound 5 ms)");
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}

/// Issue #25 item 1: a second `plant-sim` started on a running instance used to take the
/// controller over (it followed the new sensor stream; the launched plant ran open loop on commands
/// computed for the other). The controller refuses the second source, counts it, says so in the
/// record, and ends the run: its plant is told to shut down and the launch fails. For the paper's
/// joint (the second plant from the run's own config.toml, as the issue did it) and the Panda.
#[test]
fn a_second_plant_on_the_instance_is_refused_and_ends_the_run_safely() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    for arm in [false, true] {
        let inst = TestInstance::new(if arm { "twoplant_arm" } else { "twoplant" });
        let out = inst.path("run");
        let mut args = vec!["launch", "--instance", &inst.name, "--out", &out, "--duration", "5", "--json"];
        let panda;
        if arm {
            // The Panda without its step (held in gravity-comp), its URDF named by absolute path.
            let root = env!("CARGO_MANIFEST_DIR");
            let text = std::fs::read_to_string(format!("{root}/config/panda.toml")).unwrap();
            let text = text
                .replace("arm_step_joint = 4", "# no step")
                .replace("\"urdf/panda.urdf\"", &format!("{:?}", format!("{root}/config/urdf/panda.urdf")));
            panda = inst.path("panda.toml");
            std::fs::write(&panda, text).unwrap();
            args.extend(["--config", &panda]);
        }
        let launch = Watched::spawn("launch", &args);
        let first_plant = wait_for_role(&inst.name, "plant-sim");
        std::thread::sleep(Duration::from_millis(2000));
        let config = format!("{out}/config.toml");
        let second = Watched::spawn(
            "plant-sim",
            &["plant-sim", "--config", &config, "--instance", &inst.name, "--duration", "3", "--connect-timeout", "5"],
        );
        let (status, stdout, stderr) = launch.wait(Duration::from_secs(60));
        let _ = second.wait(Duration::from_secs(30));
        assert_eq!(status.code(), Some(1), "arm {arm}:\n{stdout}\n{stderr}");
        assert!(stderr.contains("a second sensor source"), "arm {arm}: {stderr}");
        let report: Value = serde_json::from_str(&stdout).unwrap();
        assert_eq!(report["ok"], false, "{report:#}");
        let c = read_json(&format!("{out}/controller_report.json"));
        assert_eq!(c["end"], "second_sensor_source", "arm {arm}: {c:#}");
        assert!(c["sensor_samples_from_second_publisher"].as_u64().unwrap() >= 1, "{c:#}");
        // The second plant's numbering is not a gap of the first; the first's own samples may be
        // lost in a controller stall longer than its input buffer (an 18 ms cycle seen in CI, the
        // Panda's, in the cycle the second plant's publisher appeared).
        let gaps = c["sensor_seq_gaps"].as_u64().unwrap();
        assert!(gaps <= lost_in_own_stall(&c), "arm {arm}: the second numbering is not a gap of the first: {c:#}");
        // The launched plant was told to stop, at once, not left on foreign commands for 3 s.
        let p = read_json(&format!("{out}/plant_report.json"));
        assert_eq!(p["end"], "controller_shutdown", "arm {arm}: {p:#}");
        // (the second plant starts ~2 s into the 5 s scenario; its own start-up under load adds
        // up to a second: well before the scenario's 5000 samples either way)
        let published = p["samples_published"].as_u64().unwrap();
        assert!((1000..4000).contains(&published), "arm {arm}: the plant ran on {published} samples: {p:#}");
        assert!(first_plant > 0);
        // Recorded: the refusal, with who publishes, in the run's /log.
        let check = mcap_check(&format!("{out}/flexjoint.mcap"), &["--series", "/log.message"]);
        let log: Vec<&str> =
            check["series"]["/log.message"].as_array().unwrap().iter().filter_map(|m| m.as_str()).collect();
        assert!(
            log.iter().any(|m| m.contains("a second sensor source") && m.contains("plant-sim (pid")),
            "arm {arm}: {log:?}"
        );
        assert_no_processes_left(&inst.name, Duration::from_secs(5));
        inst.assert_clean_after_run();
    }
}

/// The sensor samples a controller can lose to its own stall: a period longer than its input
/// buffer (`LOOP_INPUT` samples) drops the oldest, and each lost sample is at most one gap. Zero
/// for a run without such a stall, so a gap with no stall to explain it still fails.
fn lost_in_own_stall(controller_report: &Value) -> u64 {
    let period_ns = flexjoint_common::config::Config::default().timing.period_s * 1e9;
    let longest_ns = controller_report["period"]["max_ns"].as_f64().unwrap();
    let buffer = flexjoint_ipc::services::port_qos::LOOP_INPUT as f64;
    (longest_ns / period_ns - buffer).max(0.0).ceil() as u64
}

fn inject(inst: &TestInstance, args: &[&str]) {
    ok(&flexjoint(&[&["inject", "--instance", &inst.name][..], args].concat()), "inject");
}

/// Issue #17 item 2: a second `flexjoint controller` on a running instance used to command the
/// actuator alongside the first. It is refused at its start, naming the one that runs.
#[test]
fn a_second_controller_is_refused_at_its_start_naming_the_running_one() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("twoctl");
    let (logger, controller, plant) = start_stack(&inst, "3", &[]);
    let o = flexjoint(&["controller", "--instance", &inst.name, "--duration", "3", "--connect-timeout", "5"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    let first = format!("controller (pid {})", controller.proc.pid());
    assert!(err.contains("already has a commander") && err.contains(&first), "{err}");
    finished(plant, "plant-sim");
    finished(controller, "controller");
    finished(logger, "logger");
    let p = read_json(&inst.path("run/plant_report.json"));
    assert_eq!(p["commands_from_second_publisher"], 0, "{p:#}");
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}

/// Issue #17 item 2: the plant applies only the commands of the publisher it accepted; plausible
/// commands (150 Nm) of a second one are rejected and counted while the first is connected.
#[test]
fn the_plant_rejects_plausible_commands_of_a_second_publisher() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("rogue");
    let (logger, controller, plant) = start_stack(&inst, "3", &[]);
    std::thread::sleep(Duration::from_millis(300));
    inject(&inst, &["--topic", "command", "--kind", "rogue", "--count", "20", "--interval-ms", "5"]);
    finished(plant, "plant-sim");
    finished(controller, "controller");
    finished(logger, "logger");
    let p = read_json(&inst.path("run/plant_report.json"));
    assert_eq!(p["commands_from_second_publisher"], 20, "{p:#}");
    assert_eq!(p["commands_rejected"], 20, "{p:#}");
    let max_applied = p["max_abs_applied_torque_nm"].as_f64().unwrap();
    assert!(max_applied < 150.0, "a rogue command reached the actuator: {max_applied} Nm");
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}

/// Issue #17 item 3: the last sample of a non-finite safety stop carries SHUTDOWN but NaN values;
/// the real-time controller used to drop it as implausible before looking at the flag (and ran on
/// until "plant silent"); from its own plant it ends the run at once (the mock-clock test
/// `a_shutdown_sample_with_non_finite_values_ends_the_run_without_a_cycle_on_it`). From another
/// publisher (issue #25: one plant per controller) such a sample is not the plant's last: it is a
/// second sensor source, which ends the run at once too, as a failure, and tells the plant.
#[test]
fn a_shutdown_sample_from_a_second_publisher_ends_the_realtime_run_at_once_as_a_second_source() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("nanshut");
    let (dir, controller, plant) = start_pair(&inst, "5");
    std::thread::sleep(Duration::from_millis(500));
    inject(&inst, &["--topic", "sensor", "--kind", "nan", "--shutdown", "--count", "1"]);
    let (status, _, err) = controller.wait(Duration::from_secs(30));
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("a second sensor source"), "{err}");
    let c = read_json(&format!("{dir}/controller_report.json"));
    assert_eq!(c["end"], "second_sensor_source", "{c:#}");
    assert_eq!(c["sensor_samples_from_second_publisher"], 1, "{c:#}");
    assert!(c["cycles"].as_u64().unwrap() < 3000, "ran on after the foreign sample: {c:#}");
    finished(plant, "plant-sim");
    let p = read_json(&format!("{dir}/plant_report.json"));
    assert_eq!(p["end"], "controller_shutdown", "{p:#}");
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}

/// Issue #17 item 3: a plant whose controller connected but never sent a command ran its whole
/// scenario and exited 0. A run that controlled nothing fails.
#[test]
fn a_plant_that_never_got_a_command_does_not_exit_0() {
    let inst = TestInstance::new("nocmd");
    // A "controller" that connects (command publisher, sensor subscriber) and never commands.
    let instance = flexjoint_ipc::services::Instance::new(&inst.name).unwrap();
    let node = instance.create_node("mute").unwrap();
    let command = flexjoint_ipc::services::open_command(&node).unwrap();
    let publisher = command.publisher_builder().create().unwrap();
    let sensor = flexjoint_ipc::services::open_sensor(&node).unwrap();
    let subscriber = sensor.subscriber_builder().create().unwrap();
    let o = flexjoint(&["plant-sim", "--instance", &inst.name, "--duration", "0.3", "--out", &inst.path("run")]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("without a single command applied"), "{err}");
    let p = read_json(&inst.path("run/plant_report.json"));
    assert_eq!(p["commands_applied"], 0, "{p:#}");
    drop((subscriber, sensor, publisher, command, node));
    inst.assert_clean_after_run();
}

#[test]
fn bad_samples_are_rejected_counted_and_never_reach_the_actuator() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("bad");
    let (dir, controller, plant) = start_pair(&inst, "3");
    std::thread::sleep(Duration::from_millis(300));
    // Commands only: a sensor sample of a second publisher ends the run (one plant per
    // controller, `a_second_plant_on_the_instance_is_refused_and_ends_the_run_safely`); the
    // controller's rejection of an implausible sample of its own plant is a unit test (loops.rs).
    for kind in ["nan", "inf", "huge"] {
        inject(&inst, &["--topic", "command", "--kind", kind, "--count", "20", "--interval-ms", "5"]);
    }
    finished(plant, "plant-sim");
    finished(controller, "controller");
    let p = read_json(&format!("{dir}/plant_report.json"));
    let c = read_json(&format!("{dir}/controller_report.json"));
    assert_eq!(p["commands_rejected"], 60, "{p:#}");
    assert_eq!(c["rejected_samples"], 0, "{c:#}");
    let max_applied = p["max_abs_applied_torque_nm"].as_f64().expect("a finite number");
    assert!(max_applied.is_finite() && max_applied <= 200.0, "{max_applied}");
    assert!(c["metrics"]["max_abs_tau_m"].as_f64().unwrap() < 200.0);
    // The injector's own numbering does not show up as lost samples of the real publishers: no
    // gap, unless the controller itself stalled longer than its 16-sample input buffer (a
    // hypervisor stall of this VM, seen in CI), and then at most the samples of that stall.
    let gaps = c["sensor_seq_gaps"].as_u64().unwrap();
    assert!(gaps <= lost_in_own_stall(&c), "{gaps} sensor gaps: {c:#}");
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}

#[test]
fn divergence_ends_in_a_safe_stop_with_a_reason_not_nan() {
    // The PD+DOB pendulum mode grows with bl = 0 (docs/PHYSICS.md §7): left alone long enough it
    // leaves the link limits. In-process first (fast), then the real stack in lockstep.
    let o = flexjoint(&["simulate", "--duration", "600", "--json"]);
    assert_eq!(o.status.code(), Some(1), "a safety stop is a failed run");
    let j: Value = serde_json::from_slice(&o.stdout).unwrap();
    let stop = j["safety_stop"].as_str().expect("a reason");
    assert!(stop.contains("beyond its limit"), "{stop}");
    assert!(j["rms_e"].as_f64().unwrap().is_finite());

    let inst = TestInstance::new("div");
    let cfg = inst.path("tight.toml");
    // PD+DOB holds only 0.29 Nm of the 2 Nm step (§6), so the link settles near 0.016 rad: a
    // 0.01 rad limit is left within the first swing.
    std::fs::write(&cfg, "[plant]\nlink_angle_limit_rad = 0.01\n").unwrap();
    let out = inst.path("run");
    let o = flexjoint(&[
        "launch",
        "--lockstep",
        "--config",
        &cfg,
        "--instance",
        &inst.name,
        "--out",
        &out,
        "--duration",
        "5",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("plant-sim failed: exit code 1"), "{err}");
    // The process's own reason, from its log, in launch's verdict.
    assert!(err.contains("exit code 1 (plant-sim: error: plant-sim: safety stop: joint 1 link angle"), "{err}");
    let log = std::fs::read_to_string(format!("{out}/plant-sim.log")).unwrap();
    assert!(log.contains("safety stop: joint 1 link angle"), "{log}");
    // Issue #30: the file's verdict, recomputed by `report`, is FAILED by the safety stop.
    let o = flexjoint(&["report", &out, "--json"]);
    ok(&o, "report");
    let file: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(file["verdict"]["verdict"], "FAILED", "{:#}", file["verdict"]);
    let first = &file["verdict"]["findings"][0];
    assert_eq!(first["rule"], "safety_stop", "{:#}", file["verdict"]);
    assert!(first["reason"].as_str().unwrap().contains("link angle"), "{first:#}");
    let check =
        mcap_check(&format!("{out}/flexjoint.mcap"), &["--series", "/plant/truth.status,/plant/truth.q_rad[0]"]);
    let status = series(&check, "/plant/truth.status");
    assert!(status.last().is_some_and(|&s| s as u64 & SAFETY_STOP_BIT != 0), "the last sample says why");
    assert!(series(&check, "/plant/truth.q_rad[0]").iter().all(|q| q.is_finite()));
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}

#[test]
fn after_kill_9_of_the_whole_stack_a_new_launch_starts_without_cleanup() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("k9");
    let out = inst.path("run1");
    let launch = Proc::spawn("launch", &["launch", "--instance", &inst.name, "--out", &out, "--duration", "30"]);
    let t = std::time::Instant::now();
    while processes_of(&inst.name).len() < 4 {
        assert!(t.elapsed() < Duration::from_secs(20), "{:?}", processes_of(&inst.name));
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(800));
    // Everything at once, the launcher included: no one gets to clean up.
    for line in processes_of(&inst.name) {
        let pid: i32 = line.split(':').next().unwrap().parse().unwrap();
        unsafe { libc::kill(pid, libc::SIGKILL) };
    }
    let _ = launch.wait(Duration::from_secs(5));
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    let leftovers = flexjoint_ipc::services::Instance::new(&inst.name).unwrap().shm_files();
    assert!(!leftovers.is_empty(), "the crash left shared memory behind (else this test tests nothing)");
    let o =
        flexjoint(&["launch", "--lockstep", "--instance", &inst.name, "--out", &inst.path("run2"), "--duration", "1"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}
