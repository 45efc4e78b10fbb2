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
    for attempt in 1..=3 {
        if realtime_run_once(attempt) {
            return;
        }
    }
}

/// One real-time run and its checks; false if a machine stall disrupted it (run again).
fn realtime_run_once(attempt: u32) -> bool {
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
    // The kernel's effective CPU latency limit while the stack holds its request (None: not
    // readable by this user).
    let qos_during = read_cpu_dma_latency();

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
    // PM QoS: the default asks for 0 us; held => the kernel's limit was 0 while the run lasted.
    let qos = &report["cpu_latency"];
    assert_eq!(qos["requested_us"].as_u64(), Some(0), "{qos}");
    if qos["held"].as_bool().unwrap() {
        assert_eq!(qos["effective_us"].as_i64(), Some(0), "{qos}");
        if let Some(v) = qos_during {
            assert_eq!(v, 0, "/dev/cpu_dma_latency while the stack runs");
        }
        assert!(report["rt"].as_str().unwrap().contains("CPU latency QoS 0 us held"), "{report}");
    } else {
        assert!(stderr.contains("CPU latency QoS request"), "a refused request must be printed: {stderr}");
    }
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
    // A stall long enough for the fault handling to take over (the controller's stale-sensor
    // zero torque, the plant's watchdog) replaces the control law for a while: that run measures
    // the machine, not the loop (CI, 2026-12-15: 26 stale cycles, 104 missed periods in 2 s,
    // rms_e 5x simulate's). It is run again, at most three times; the settings checks above
    // passed for it all the same.
    let disrupted = report["stale_cycles"].as_u64().unwrap() + plant_report["watchdog_trips"].as_u64().unwrap();
    if disrupted > 0 && attempt < 3 {
        println!("attempt {attempt}: {disrupted} stale cycles + watchdog trips (a machine stall): again");
        return false;
    }
    let tolerance = if faults == 0 { 0.10 } else { 0.25 };
    for key in ["rms_e", "tone_amp", "ss_err", "rms_tau_m"] {
        let (a, b) = (rt[key].as_f64().unwrap(), sim[key].as_f64().unwrap());
        assert!(
            (a - b).abs() <= tolerance * b.abs(),
            "{key}: real-time {a} vs simulate with {delay_s} s delay {b} (tolerance {tolerance}, {faults} timing faults)\ncontroller: {report:#}\nplant: {plant_report:#}\nsimulate: {sim:#}"
        );
    }
    assert!(report["cycles"].as_u64().unwrap() + report["missed_periods"].as_u64().unwrap() >= 1900, "{report}");
    for f in ["wake_latency.hgrm", "period.hgrm", "exec.hgrm", "sensor_age.hgrm", "loop_delay.hgrm"] {
        let text = std::fs::read_to_string(format!("{out}/{f}")).unwrap();
        assert!(text.contains("Total count"), "{f}");
    }
    assert!(stdout.contains("wake-up latency") && stdout.contains("p99.99"), "{stdout}");
    true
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

/// The kernel's effective system-wide CPU latency limit [us] (None if not readable).
fn read_cpu_dma_latency() -> Option<i32> {
    use std::io::Read;
    let mut b = [0u8; 4];
    std::fs::File::open("/dev/cpu_dma_latency").ok()?.read_exact(&mut b).ok()?;
    Some(i32::from_ne_bytes(b))
}

/// A CPU latency request the OS refuses (here: /dev/cpu_dma_latency behind a read-only bind mount,
/// in a private mount namespace) is printed loudly, the run goes on, and the launch report, the
/// process reports and the MCAP metadata all say it was not held. Needs root (for the mount).
#[test]
fn refused_cpu_latency_request_is_reported_everywhere_and_the_run_goes_on() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    if unsafe { libc::geteuid() } != 0 || !std::path::Path::new("/dev/cpu_dma_latency").exists() {
        eprintln!("not root or no /dev/cpu_dma_latency: refusal test skipped");
        return;
    }
    let inst = TestInstance::new("qos");
    let out = inst.path("out");
    let ro = inst.path("ro-qos");
    std::fs::write(&ro, []).unwrap();
    let exe = env!("CARGO_BIN_EXE_flexjoint");
    let script = format!(
        "mount --bind {ro} /dev/cpu_dma_latency && mount -o remount,ro,bind /dev/cpu_dma_latency && \
         exec {exe} launch --json --duration 1 --instance {} --out {out}",
        inst.name
    );
    let o = std::process::Command::new("unshare").args(["--mount", "sh", "-c", &script]).output().expect("unshare");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        ran_to_end(&o.status, &o.stderr),
        "launch with a refused PM QoS request must still run: {:?}\n{stderr}",
        o.status
    );
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["ok"], true, "{report:#}");
    for role in ["controller", "plant-sim"] {
        let r = &report["rt"][role];
        assert_eq!(r["cpu_latency"]["held"], false, "{role}: {r:#}");
        assert!(r["rt"].as_str().unwrap().contains("CPU latency QoS NOT held (0 us refused)"), "{role}: {r:#}");
        let refusals = r["rt_refusals"].as_array().unwrap();
        assert!(refusals.iter().any(|x| x.as_str().unwrap().contains("Read-only file system")), "{role}: {r:#}");
        assert!(
            stderr.lines().any(|l| l.starts_with(&format!("{role}: WARNING: CPU latency QoS request"))),
            "{role}'s refusal not printed loudly:\n{stderr}"
        );
    }
    let check = mcap_check(&format!("{out}/flexjoint.mcap"), &[]);
    let meta = &check["metadata"]["rt_settings"];
    for role in ["controller", "plant-sim"] {
        assert!(meta[role].as_str().unwrap().contains("CPU latency QoS NOT held"), "{meta:#}");
    }
    inst.assert_clean_after_run();
}
