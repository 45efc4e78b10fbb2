//! The driver contract in other languages (issue #26): the generated Python and C bindings match
//! the Rust layouts and the checked-in copies, and the shipped Python driver runs the joint in
//! place of plant-sim — under `launch --external-plant`, started by launch or by hand, in real
//! time and in lockstep (where it equals `simulate`'s joint) — with its death detected and named.

mod support;
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};
use support::*;

/// Real-time runs one at a time (they would measure each other, and starve each other's loggers).
static REALTIME: Mutex<()> = Mutex::new(());

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const PY_BINDINGS: &str = "examples/python/flexjoint_contract.py";
const C_BINDINGS: &str = "examples/c/flexjoint_contract.h";
const PLANT_PY: &str = "examples/python/plant.py";

fn generated(flag: &str) -> String {
    let out = flexjoint(&["contract", flag]);
    ok(&out, &format!("contract {flag}"));
    String::from_utf8(out.stdout).unwrap()
}

/// The checked-in bindings are what `contract --python` / `--c` generate now (with
/// `FLEXJOINT_BLESS=1` they become it): a field added in Rust without regenerating fails here.
#[test]
fn the_checked_in_bindings_are_the_generated_ones() {
    for (flag, file) in [("--python", PY_BINDINGS), ("--c", C_BINDINGS)] {
        let fresh = generated(flag);
        let path = format!("{ROOT}/{file}");
        if std::env::var_os("FLEXJOINT_BLESS").is_some() {
            std::fs::write(&path, &fresh).unwrap();
        }
        let committed = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            committed == fresh,
            "{file} differs from `flexjoint contract {flag}`: regenerate it (FLEXJOINT_BLESS=1 cargo test --test driver)"
        );
    }
}

/// The header compiles warning-free as C11, and its static asserts are live: the same header with
/// one size or one offset off by 8 bytes is refused by the compiler.
#[test]
fn the_c_header_compiles_and_refuses_a_layout_that_differs() {
    let inst = TestInstance::new("c_header");
    let header = generated("--c");
    let compile = |h: &str, tag: &str| {
        let dir = inst.dir.join(tag);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("flexjoint_contract.h"), h).unwrap();
        std::fs::write(
            dir.join("driver.c"),
            "#include \"flexjoint_contract.h\"\n#include <string.h>\nint main(void) {\n    flexjoint_joint_sensor_sample s;\n    memset(&s, 0, sizeof s);\n    s.status = FLEXJOINT_JOINT_SENSOR_SAMPLE_SHUTDOWN;\n    s.tau_nm[FLEXJOINT_MAX_JOINTS - 1] = 1.0;\n    return (int)(sizeof(flexjoint_motor_command) == 0) + (int)strlen(FLEXJOINT_SENSOR) * 0;\n}\n",
        )
        .unwrap();
        Command::new("cc")
            .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-o"])
            .arg(dir.join("driver"))
            .arg(dir.join("driver.c"))
            .output()
            .expect("run cc")
    };
    let out = compile(&header, "ok");
    ok(&out, "cc -std=c11 -Wall -Wextra -Werror on the generated header");
    let size = header.find("flexjoint_joint_sensor_sample) == ").expect("a size assert");
    let at = size + "flexjoint_joint_sensor_sample) == ".len();
    let n: usize = header[at..].split(',').next().unwrap().trim().parse().unwrap();
    let wrong_size = format!("{}{}{}", &header[..at], n + 8, &header[at + n.to_string().len()..]);
    let out = compile(&wrong_size, "size");
    assert!(!out.status.success(), "a header whose sensor size is off still compiled");
    assert!(String::from_utf8_lossy(&out.stderr).contains("size differs from the stack's"));
    let wrong_offset = header.replacen("tau_nm) == 40,", "tau_nm) == 48,", 1);
    assert_ne!(wrong_offset, header, "the sensor's tau_nm offset assert moved: update this test");
    let out = compile(&wrong_offset, "offset");
    assert!(!out.status.success(), "a header whose tau_nm offset is off still compiled");
    assert!(String::from_utf8_lossy(&out.stderr).contains("offset differs from the stack's"));
}

/// Python (ctypes, no iceoryx2 needed) lays the payloads out as Rust does, and the module's
/// type names, QoS, root path and prefix are the ones `contract --json` gives for an instance.
#[test]
fn the_python_module_matches_the_contract_of_an_instance() {
    let inst = TestInstance::new("py_contract");
    let script = r#"
import ctypes, json, sys
sys.path.insert(0, sys.argv[1])
import flexjoint_contract as fj
payloads = {}
for t in fj.PAYLOADS:
    payloads[t.type_name()] = {
        "size": ctypes.sizeof(t), "alignment": ctypes.alignment(t),
        "offsets": {name: getattr(t, name).offset for name, _ in t._fields_},
    }
print(json.dumps({
    "payloads": payloads, "root_path": fj.root_path(sys.argv[2]), "prefix": fj.prefix(sys.argv[2]),
    "qos": fj.PUBSUB_QOS, "event_qos": fj.EVENT_QOS, "safe_overflow": [fj.safe_overflow(False), fj.safe_overflow(True)],
    "wait_for": fj.START_WAIT_FOR, "period_s": fj.load_config(sys.argv[3])["timing"]["period_s"],
}))
"#;
    let config = inst.path("cfg.toml");
    std::fs::write(&config, "[timing]\nperiod_s = 0.002\n").unwrap();
    let out = Command::new("python3")
        .args(["-c", script, &format!("{ROOT}/examples/python"), &inst.name, &config])
        .output()
        .unwrap();
    ok(&out, "python3 import flexjoint_contract");
    let py: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for lockstep in [false, true] {
        let mut args = vec!["contract", "--json", "--instance", &inst.name, "--config", &config];
        if lockstep {
            args.push("--lockstep");
        }
        let out = flexjoint(&args);
        ok(&out, "contract --json");
        let c: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(py["root_path"], c["iceoryx2"]["root_path"]);
        assert_eq!(py["prefix"], c["iceoryx2"]["prefix"]);
        assert_eq!(py["wait_for"], c["start"]["wait_for"]);
        assert_eq!(py["period_s"], c["timing"]["period_s"], "load_config reads the file over the defaults");
        for svc in c["services"].as_array().unwrap() {
            let name = svc["service"].as_str().unwrap();
            let mut q = svc["qos"].clone();
            if svc["pattern"] == "event" {
                assert_eq!(py["event_qos"], q, "{name}");
                continue;
            }
            let overflow = q.as_object_mut().unwrap().remove("enable_safe_overflow").unwrap();
            assert_eq!(py["safe_overflow"][usize::from(lockstep)], overflow, "{name}");
            assert_eq!(py["qos"][name], q, "{name}");
            let p = &svc["payload"];
            let got = &py["payloads"][p["type_name"].as_str().unwrap()];
            assert_eq!(got["size"], p["size"], "{name}");
            assert_eq!(got["alignment"], p["alignment"], "{name}");
            for f in p["fields"].as_array().unwrap() {
                assert_eq!(got["offsets"][f["name"].as_str().unwrap()], f["offset"], "{name}.{}", f["name"]);
            }
        }
    }
    // The module's own check refuses a layout that differs (here: an offset it was told wrong).
    let module = std::fs::read_to_string(format!("{ROOT}/{PY_BINDINGS}")).unwrap();
    let bad = module.replacen("\"tau_nm\": 40,", "\"tau_nm\": 48,", 1);
    assert_ne!(bad, module, "the sensor's tau_nm offset moved: update this test");
    let dir = inst.dir.join("bad");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("flexjoint_contract.py"), bad).unwrap();
    let out = Command::new("python3").args(["-c", "import flexjoint_contract"]).current_dir(&dir).output().unwrap();
    assert!(!out.status.success(), "a module told a wrong offset imported");
    assert!(String::from_utf8_lossy(&out.stderr).contains("tau_nm: ctypes puts it at 40, the stack at 48"));
}

/// `launch --external-plant [launch_args] -- python plant.py [driver_args]`.
fn launch_with_python_driver(inst: &TestInstance, launch_args: &[&str], driver_args: &[&str]) -> std::process::Output {
    let py = iceoryx2_python();
    let out_dir = inst.path("run");
    let mut args = vec!["launch", "--instance", &inst.name, "--out", &out_dir, "--external-plant"];
    args.extend_from_slice(launch_args);
    let plant = format!("{ROOT}/{PLANT_PY}");
    args.extend_from_slice(&["--", &py, &plant]);
    args.extend_from_slice(driver_args);
    flexjoint(&args)
}

/// The messages of `topic` in the run's MCAP: all there, in order, from seq 0.
fn whole_topic(check: &serde_json::Value, topic: &str) -> u64 {
    let c = &check["channels"][topic];
    let n = c["messages"].as_u64().unwrap_or(0);
    assert!(n > 0, "{topic}: {c:#}");
    assert_eq!(c["gaps"].as_u64(), Some(0), "{topic}: {c:#}");
    assert_eq!(c["first_seq"].as_u64(), Some(0), "{topic}: {c:#}");
    assert_eq!(c["last_seq"].as_u64(), Some(n - 1), "{topic}: {c:#}");
    n
}

/// `launch --external-plant -- python plant.py` for 5 s in real time: the run ends on the driver's
/// SHUTDOWN, no sample refused, no sequence gap, the record whole, the loop delay reported (from
/// the driver's own report) and its median inside the loop's delay margin, the shipped gains track
/// on the Python joint, no file left. A run whose loop delay the host pushed past the margin in
/// more cycles than the rule allows (the `loop_delay` rule: a late wake-up of the driver or the
/// controller) cannot judge the tracking and is run again, at most three times in all.
#[test]
fn the_python_driver_runs_the_joint_under_launch_in_real_time() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    const ATTEMPTS: u32 = 3;
    for attempt in 1..=ATTEMPTS {
        let inst = TestInstance::new("py_rt");
        let out = launch_with_python_driver(&inst, &["--duration", "5"], &[]);
        ran(&out, "launch --external-plant -- python plant.py");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("plant (external driver "), "{text}");
        assert!(text.contains("process driver: exit code 0"), "{text}");
        assert!(
            text.contains("loop delay (plant)") && text.contains("loop delay: worst "),
            "no loop delay reported:\n{text}"
        );
        let (_, driver) = assert_driver_run_is_whole(&inst, "real-time");
        // A driver that applied the commands a period late would have its median loop delay past
        // the loop's delay margin (0.86 ms) in every run; the host's tail never moves the median.
        let margin_us: f64 = text
            .split("the loop's delay margin ")
            .nth(1)
            .and_then(|t| t.split(" us").next())
            .and_then(|m| m.parse().ok())
            .unwrap_or_else(|| panic!("no delay margin in the report:\n{text}"));
        let p50_us = driver["loop_delay"]["p50_ns"].as_f64().unwrap() / 1e3;
        println!("attempt {attempt}: loop delay p50 {p50_us:.0} us, delay margin {margin_us:.0} us");
        assert!(p50_us < margin_us, "the Python driver's loop delay p50 {p50_us} us is past the margin {margin_us} us");
        // The shipped gains track on the Python joint as on simulate's: the verdict's tracking rule
        // (rms e within 1.25 x simulate's + 0.1 Nm) and saturation rule hold, in a run whose loop
        // delay stayed inside the margin (a stall of the controller trips the watchdog and the stall
        // rule: timing, accepted by `ran` as for every real-time test here).
        if text.contains("DEGRADED loop_delay:") {
            if attempt < ATTEMPTS {
                println!("attempt {attempt}: the loop delay passed the margin (the host): again");
                continue;
            }
            println!("attempt {attempt}: the loop delay passed the margin in every run: tracking not judged");
            return;
        }
        for rule in ["tracking:", "saturation:"] {
            assert!(!text.contains(rule), "{rule} broken on the Python joint:\n{text}");
        }
        return;
    }
}

/// The same in lockstep under launch: OK, every sample in step, the record whole.
#[test]
fn the_python_driver_runs_the_joint_under_launch_in_lockstep() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("py_ls_launch");
    let out = launch_with_python_driver(&inst, &["--lockstep", "--duration", "2"], &[]);
    ok(&out, "launch --lockstep --external-plant -- python plant.py");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("result: OK"), "{text}");
    let (ctrl, _) = assert_driver_run_is_whole(&inst, "lockstep");
    assert_eq!(ctrl["commands"].as_u64(), Some(2000), "one command per sample in lockstep");
}

/// The driver's run and its record: its report read, no refused sample, no gap, every sample and
/// command in the MCAP (official reader), nothing of the instance left. Returns the controller's
/// and the driver's reports.
fn assert_driver_run_is_whole(inst: &TestInstance, mode: &str) -> (serde_json::Value, serde_json::Value) {
    let log = std::fs::read_to_string(inst.path("run/driver.log")).unwrap();
    assert!(log.contains(&format!("{mode} run ended (rc 0)")), "{log}");
    let driver = read_json(&inst.path("run/plant_report.json"));
    let ctrl = read_json(&inst.path("run/controller_report.json"));
    assert_eq!(driver["mode"], mode);
    assert_eq!(driver["end"], "scenario_complete", "the driver ends the scenario, as plant-sim does");
    assert_eq!(driver["commands_rejected"], 0, "{driver:#}");
    assert_eq!(ctrl["rejected_samples"], 0, "{ctrl:#}");
    assert_eq!(ctrl["sensor_seq_gaps"], 0, "{ctrl:#}");
    let samples = driver["samples_published"].as_u64().unwrap();
    let check = mcap_check(&inst.path("run/flexjoint.mcap"), &[]);
    assert_eq!(whole_topic(&check, "/joint/sensor"), samples, "every sample the driver sent, the SHUTDOWN one too");
    assert_eq!(whole_topic(&check, "/plant/truth"), samples);
    assert_eq!(whole_topic(&check, "/motor/command"), ctrl["commands"].as_u64().unwrap());
    if mode == "real-time" {
        assert!(driver["loop_delay"]["count"].as_u64().unwrap() > 0, "{driver:#}");
    }
    inst.assert_clean_after_run();
    (ctrl, driver)
}

/// A driver that ends without its SHUTDOWN sample breaks the duty: the controller waits for the
/// plant's silence bound, launch names the driver and the missing sample, and the MCAP is finished.
#[test]
fn a_driver_that_ends_without_shutdown_is_named_and_the_record_finished() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("py_noshut");
    let out = launch_with_python_driver(&inst, &["--duration", "1"], &["--skip-shutdown"]);
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("the external driver ended at t = ") && err.contains("without a SHUTDOWN sample"), "{err}");
    let check = mcap_check(&inst.path("run/flexjoint.mcap"), &[]);
    assert!(whole_topic(&check, "/joint/sensor") >= 990, "{check:#}");
    inst.assert_clean_after_run();
}

/// In lockstep the Python joint is the paper's model: its torque trace equals `simulate`'s (same
/// equations, RK4 and step in another language: equal to rounding, not to the bit).
#[test]
fn the_python_driver_in_lockstep_is_simulates_joint() {
    let inst = TestInstance::new("py_ls");
    let trace = inst.path("trace.csv");
    let common = ["--instance", &inst.name, "--duration", "0.5"];
    let controller =
        Proc::spawn("controller", &[&["controller", "--lockstep", "--trace", &trace][..], &common].concat());
    let py = iceoryx2_python();
    let plant = format!("{ROOT}/{PLANT_PY}");
    let driver = Command::new(&py)
        .args([&plant, "--lockstep", "--wait-subscribers", "1"])
        .args(common)
        .output()
        .expect("run plant.py");
    ok(&driver, "plant.py --lockstep");
    ok(&controller.wait(Duration::from_secs(30)), "controller --lockstep");
    inst.assert_clean_after_run();
    let sim = inst.path("sim.csv");
    ok(&flexjoint(&["simulate", "--duration", "0.5", "--csv", &sim]), "simulate");
    for (column, tol) in [("tau_nm", 1e-6), ("tau_m_nm", 1e-6)] {
        let a = csv_column(&trace, column);
        let b = csv_column(&sim, column);
        assert_eq!(a.len(), 500, "{column}: one row per period");
        assert_eq!(a.len(), b.len());
        let worst = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x.parse::<f64>().unwrap() - y.parse::<f64>().unwrap()).abs())
            .fold(0.0, f64::max);
        assert!(worst < tol, "{column}: the Python joint differs from simulate's by up to {worst}");
    }
}

/// The minimal Rust driver (examples/minimal_driver.rs), on the stack's public API around
/// plant-sim's own model, runs an arm (two-link) under `launch --lockstep --external-plant`, and its
/// joints' sensor record equals plant-sim's in the same run, bit for bit: plant-sim is a driver of
/// the same contract.
#[test]
fn the_minimal_rust_driver_is_plant_sim_under_the_contract() {
    let exe = std::env::current_exe().unwrap();
    let profile_dir = exe.parent().unwrap().parent().unwrap();
    let example = profile_dir.join("examples/minimal_driver");
    if !example.exists() {
        // `cargo test` builds the examples; `cargo test --test driver` alone does not. Build it in
        // this test's own profile (target/release: `--release`; target/debug: the dev profile).
        let profile = match profile_dir.file_name().and_then(|n| n.to_str()) {
            Some("debug") => "dev",
            Some(other) => other,
            None => "dev",
        };
        let built = Command::new(env!("CARGO"))
            .args(["build", "--profile", profile, "--example", "minimal_driver"])
            .status()
            .unwrap();
        assert!(built.success(), "cargo build --example minimal_driver failed");
    }
    let config = format!("{ROOT}/config/two-link.toml");
    let series = "/joint/sensor.tau_nm,/joint/sensor.link_angle_rad,/motor/command.tau_m_nm";
    let mut records = Vec::new();
    for driver in [Some(example.display().to_string()), None] {
        let inst = TestInstance::new(if driver.is_some() { "min_drv" } else { "min_ref" });
        let run = inst.path("run");
        let mut args = vec![
            "launch",
            "--config",
            &config,
            "--instance",
            &inst.name,
            "--out",
            &run,
            "--lockstep",
            "--duration",
            "1",
        ];
        if let Some(d) = &driver {
            args.extend_from_slice(&["--external-plant", "--", d]);
        }
        let out = flexjoint(&args);
        ok(&out, &format!("launch --lockstep with {}", driver.as_deref().unwrap_or("plant-sim")));
        let check = mcap_check(&format!("{run}/flexjoint.mcap"), &["--series", series]);
        assert_eq!(whole_topic(&check, "/joint/sensor"), 1001);
        records.push(check["series"].clone());
        inst.assert_clean_after_run();
    }
    assert!(records[0] == records[1], "the minimal driver's record differs from plant-sim's");
}

/// A driver that dies mid-run (SIGKILL) is named: by launch's own child status when launch
/// started it; by its pid (found from its sensor publisher) when it was started by hand, which
/// otherwise runs as the launched one does.
#[test]
fn a_driver_started_by_hand_is_supervised_and_its_death_named() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let py = iceoryx2_python();
    let plant = format!("{ROOT}/{PLANT_PY}");
    // By hand, to its end.
    let inst = TestInstance::new("py_peer");
    let (launch, mut driver) = launch_then_driver_by_hand(&inst, "1");
    assert!(driver.wait().unwrap().success(), "plant.py by hand failed");
    let (status, stdout, stderr) = launch.wait(Duration::from_secs(60));
    assert!(ran_to_end(&status, stderr.as_bytes()), "{status:?}\n{stdout}\n{stderr}");
    assert!(stderr.contains("external driver plant-py (pid "), "{stderr}");
    assert!(stdout.contains("plant: no plant report: external driver (plant-py (pid "), "{stdout}");
    inst.assert_clean_after_run();

    // By hand, killed at 0.5 s.
    let inst = TestInstance::new("py_peer_kill");
    let (launch, mut driver) = launch_then_driver_by_hand(&inst, "5");
    launch.wait_for_line("external driver plant-py (pid", Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(500));
    driver.kill().unwrap();
    driver.wait().unwrap();
    let (status, stdout, stderr) = launch.wait(Duration::from_secs(60));
    assert_eq!(status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("FAILED")
            && stderr.contains("the external driver plant-py (pid ")
            && stderr.contains("without a SHUTDOWN sample"),
        "{stderr}"
    );
    inst.assert_clean_after_run();

    // Started by launch, killed: launch saw its own child die.
    let inst = TestInstance::new("py_child_kill");
    let run = inst.path("run");
    let launch = Watched::spawn(
        "launch",
        &["launch", "--instance", &inst.name, "--out", &run, "--external-plant", "--duration", "5", "--", &py, &plant],
    );
    let pid = wait_for_driver_pid(&run);
    std::thread::sleep(Duration::from_millis(500));
    // SAFETY: kill on the pid of the driver this test's launch started.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let (status, stdout, stderr) = launch.wait(Duration::from_secs(60));
    assert_eq!(status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(stderr.contains("driver failed: killed by signal 9 (SIGKILL)"), "{stderr}");
    inst.assert_clean_after_run();
}

/// `launch --external-plant` of `duration` s without a driver command, then the Python driver
/// started by hand once launch says it waits, with the run's config as launch's message says.
fn launch_then_driver_by_hand(inst: &TestInstance, duration: &str) -> (Watched, std::process::Child) {
    let run = inst.path("run");
    let launch = Watched::spawn(
        "launch",
        &[
            "launch",
            "--instance",
            &inst.name,
            "--out",
            &run,
            "--external-plant",
            "--duration",
            duration,
            "--driver-timeout",
            "30",
        ],
    );
    launch.wait_for_line("waiting up to 30 s for an external driver", Duration::from_secs(30));
    let config = format!("{run}/config.toml");
    let plant = format!("{ROOT}/{PLANT_PY}");
    let driver =
        Command::new(iceoryx2_python()).args([&plant, "--instance", &inst.name, "--config", &config]).spawn().unwrap();
    (launch, driver)
}

/// The pid of the driver launch started, once its log says its run started.
fn wait_for_driver_pid(run: &str) -> i32 {
    let t = Instant::now();
    loop {
        let log = std::fs::read_to_string(format!("{run}/driver.log")).unwrap_or_default();
        if log.contains("run of instance") {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(30), "the driver did not start: {log}");
        std::thread::sleep(Duration::from_millis(10));
    }
    let plant = format!("{ROOT}/{PLANT_PY}");
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let cmd = std::fs::read(e.path().join("cmdline")).unwrap_or_default();
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        let env = std::fs::read(e.path().join("environ")).unwrap_or_default();
        if cmd.contains(&plant) && String::from_utf8_lossy(&env).contains(&format!("FLEXJOINT_RUN_DIR={run}")) {
            return e.file_name().to_string_lossy().parse().unwrap();
        }
    }
    panic!("no driver process of {run}");
}
