//! Real-time runs of the two processes over real iceoryx2: stable, close to lockstep, reporting
//! the scheduling they really got, and ending cleanly on Ctrl-C in either process.
//!
//! These tests run one at a time (a lock): two real-time stacks at once on two cores would measure
//! each other.

mod support;
use std::sync::Mutex;
use std::time::Duration;
use support::*;

static SERIAL: Mutex<()> = Mutex::new(());

#[test]
fn realtime_run_is_stable_close_to_lockstep_and_reports_what_proc_says() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("rt");
    let out = inst.path("out");
    let common = ["--instance", &inst.name, "--duration", "2", "--out", &out];
    let plant = Proc::spawn("plant-sim", &[&["plant-sim"][..], &common].concat());
    let controller = Watched::spawn("controller", &[&["controller"][..], &common].concat());

    // While it runs: what the kernel says about the loop thread.
    let line = controller.wait_for_line("loop thread tid", Duration::from_secs(20));
    let tid: i32 = line.split("tid ").nth(1).unwrap().split(':').next().unwrap().trim().parse().unwrap();
    let pid = controller.proc.pid();
    std::thread::sleep(Duration::from_millis(300));
    let policy = unsafe { libc::sched_getscheduler(tid) };
    let mut param = libc::sched_param { sched_priority: 0 };
    assert_eq!(unsafe { libc::sched_getparam(tid, &mut param) }, 0);
    let cpus = proc_status_field(&format!("/proc/{pid}/task/{tid}/status"), "Cpus_allowed_list");
    let vm_lck_kb: u64 =
        proc_status_field(&format!("/proc/{pid}/status"), "VmLck").trim_end_matches("kB").trim().parse().unwrap();

    let (status, stdout, stderr) = controller.wait(Duration::from_secs(30));
    assert!(status.success(), "controller: {status:?}\n{stdout}\n{stderr}");
    ok(&plant.wait(Duration::from_secs(10)), "plant-sim");
    inst.assert_clean_after_run();

    let report = read_json(&format!("{out}/controller_report.json"));
    assert_eq!(report["tid"].as_i64().unwrap(), tid as i64);
    assert_eq!(report["fifo"].as_bool().unwrap(), policy == libc::SCHED_FIFO, "report vs /proc policy {policy}");
    if policy == libc::SCHED_FIFO {
        assert_eq!(param.sched_priority, 80, "the configured priority");
    }
    assert_eq!(report["pinned"].as_bool().unwrap(), cpus == "1", "report vs Cpus_allowed_list {cpus}");
    assert_eq!(report["memory_locked"].as_bool().unwrap(), vm_lck_kb > 0, "report vs VmLck {vm_lck_kb} kB");
    if !report["rt_refusals"].as_array().unwrap().is_empty() {
        assert!(stderr.contains("WARNING"), "a refusal must be printed loudly: {stderr}");
    }

    // Stable and close to the in-process model of the same loop: `simulate` with the command
    // delay the plant measured (its median loop delay; the real loop applies each command ~0.26 ms
    // into its period). In quiet runs the two agree to 0.02 % (without the delay model: 1-1.5 %).
    // What remains is timing noise: a late plant tick or a missed period holds the torque one more
    // period. Tolerance: 10 %, or 25 % when the run itself reports such timing faults — either
    // still fails if the loop is unstable (its errors grow without bound) or the timing model is
    // broken.
    let plant_report = read_json(&format!("{out}/plant_report.json"));
    let delay_s = plant_report["loop_delay"]["p50_ns"].as_f64().unwrap() / 1e9;
    let sim = flexjoint(&["simulate", "--duration", "2", "--json", "--delay", &format!("{delay_s}")]);
    ok(&sim, "simulate");
    let sim: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
    let rt = &report["metrics"];
    let faults = report["missed_periods"].as_u64().unwrap()
        + report["cycles_without_new_sample"].as_u64().unwrap()
        + plant_report["missed_ticks"].as_u64().unwrap();
    let tolerance = if faults == 0 { 0.10 } else { 0.25 };
    for key in ["rms_e", "tone_amp", "ss_err", "rms_tau_m"] {
        let (a, b) = (rt[key].as_f64().unwrap(), sim[key].as_f64().unwrap());
        assert!(
            (a - b).abs() <= tolerance * b.abs(),
            "{key}: real-time {a} vs simulate with {delay_s} s delay {b} (tolerance {tolerance}, {faults} timing faults)\ncontroller: {report:#}\nplant: {plant_report:#}\nsimulate: {sim:#}"
        );
    }
    assert!(report["cycles"].as_u64().unwrap() >= 1900, "{report}");
    for f in ["wake_latency.hgrm", "period.hgrm", "exec.hgrm", "sensor_age.hgrm", "loop_delay.hgrm"] {
        let text = std::fs::read_to_string(format!("{out}/{f}")).unwrap();
        assert!(text.contains("Total count"), "{f}");
    }
    assert!(stdout.contains("wake-up latency") && stdout.contains("p99.99"), "{stdout}");
}

fn ctrl_c_ends_both(target: &str) {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("sig");
    let common = ["--instance", &inst.name, "--duration", "60"];
    let plant = Watched::spawn("plant-sim", &[&["plant-sim"][..], &common].concat());
    let controller = Watched::spawn("controller", &[&["controller"][..], &common].concat());
    controller.wait_for_line("loop thread tid", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    match target {
        "plant-sim" => plant.proc.signal(libc::SIGINT),
        _ => controller.proc.signal(libc::SIGINT),
    }
    let (cs, cout, cerr) = controller.wait(Duration::from_secs(5));
    let (ps, pout, perr) = plant.wait(Duration::from_secs(5));
    assert!(cs.success(), "controller after Ctrl-C in {target}: {cs:?}\n{cout}\n{cerr}");
    assert!(ps.success(), "plant after Ctrl-C in {target}: {ps:?}\n{pout}\n{perr}");
    assert!(cout.contains("wake-up latency"), "controller report missing:\n{cout}");
    assert!(pout.contains("loop delay"), "plant report missing:\n{pout}");
}

#[test]
fn ctrl_c_in_the_plant_ends_both_with_reports() {
    ctrl_c_ends_both("plant-sim");
}

#[test]
fn ctrl_c_in_the_controller_ends_both_with_reports() {
    ctrl_c_ends_both("controller");
}
