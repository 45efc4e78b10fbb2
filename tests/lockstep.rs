//! Two real processes over real iceoryx2 in lockstep reproduce `flexjoint simulate` exactly.

mod support;
use std::time::Duration;
use support::*;

fn lockstep_equals_simulate(mode: &str, scenario: &str) {
    let inst = TestInstance::new("ls");
    let common = ["--instance", &inst.name, "--mode", mode, "--scenario", scenario, "--duration", "2", "--lockstep"];
    let plant = Proc::spawn("plant-sim", &[&["plant-sim"][..], &common].concat());
    let trace = inst.path("trace.csv");
    let controller = Proc::spawn("controller", &[&["controller", "--trace", &trace][..], &common].concat());
    ok(&controller.wait(Duration::from_secs(60)), "controller");
    ok(&plant.wait(Duration::from_secs(10)), "plant-sim");
    inst.assert_clean_after_run();

    let sim_csv = inst.path("sim.csv");
    ok(
        &flexjoint(&["simulate", "--mode", mode, "--scenario", scenario, "--duration", "2", "--csv", &sim_csv]),
        "simulate",
    );
    for column in ["tau_nm", "tau_m_nm", "d_hat_nm", "e_nm"] {
        let from_processes = csv_column(&trace, column);
        let from_simulate = csv_column(&sim_csv, column);
        assert_eq!(from_processes.len(), 2000, "{mode}/{scenario}: {column}: one row per period");
        let first_diff = from_processes.iter().zip(&from_simulate).position(|(a, b)| a != b);
        assert_eq!(first_diff, None, "{mode}/{scenario}: {column} differs first at row {first_diff:?}");
        assert_eq!(from_processes, from_simulate);
    }
}

#[test]
fn lockstep_pd_step() {
    lockstep_equals_simulate("pd", "step");
}

#[test]
fn lockstep_pd_dob_step() {
    lockstep_equals_simulate("pd+dob", "step");
}

#[test]
fn lockstep_pd_tracking() {
    lockstep_equals_simulate("pd", "tracking");
}

#[test]
fn lockstep_pd_dob_tracking() {
    lockstep_equals_simulate("pd+dob", "tracking");
}

/// CPU time (user + system) a process has used so far [s], from /proc/<pid>/stat (proc(5):
/// fields 14 and 15, in clock ticks).
fn cpu_s(pid: i32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let fields: Vec<&str> = stat[stat.rfind(')').unwrap() + 2..].split_whitespace().collect();
    let ticks = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// The CPU a lockstep wait costs when its peer is gone or stopped: the spin is bounded
/// (`flexjoint_rt::wakeup::LOCKSTEP_SPIN`, 200 µs), then the wait polls once per nap of at most
/// 1 ms (`LOCKSTEP_POLL_MAX`). Measured on the real processes: a controller with no plant, and a
/// plant whose controller is stopped (SIGSTOP) in the middle of a run. A spinning wait would use
/// the whole 2 s; the bound here is 10 % of it.
#[test]
fn an_idle_lockstep_wait_sleeps_instead_of_spinning() {
    let idle_share = |pid: i32| {
        let (c0, t0) = (cpu_s(pid), std::time::Instant::now());
        std::thread::sleep(Duration::from_secs(2));
        (cpu_s(pid) - c0) / t0.elapsed().as_secs_f64()
    };

    // A controller waiting for a plant that never comes.
    let inst = TestInstance::new("ls_idle_c");
    let ctrl = Watched::spawn("controller", &["controller", "--lockstep", "--instance", &inst.name]);
    ctrl.wait_for_line("waiting for sensor samples", Duration::from_secs(20));
    let share = idle_share(ctrl.proc.pid());
    println!("lockstep controller without a plant: {:.2} % of a CPU", share * 100.0);
    assert!(share < 0.10, "the waiting controller used {:.0} % of a CPU", share * 100.0);
    drop(ctrl);

    // A plant whose controller stops answering mid-run, then resumes: the run still ends complete.
    let inst = TestInstance::new("ls_idle_p");
    let launch = Proc::spawn(
        "launch",
        &["launch", "--lockstep", "--instance", &inst.name, "--out", &inst.path("run"), "--duration", "60"],
    );
    let controller = wait_for_role(&inst.name, "controller");
    let plant = wait_for_role(&inst.name, "plant-sim");
    // Let the run start: the plant's CPU time grows while it steps.
    let t = std::time::Instant::now();
    while cpu_s(plant) < 0.05 {
        assert!(t.elapsed() < Duration::from_secs(20), "the lockstep run did not start");
        std::thread::sleep(Duration::from_millis(10));
    }
    unsafe { libc::kill(controller, libc::SIGSTOP) };
    // Stopped: the kernel says so ("T" in /proc/<pid>/stat) before the plant's idle time counts.
    let t = std::time::Instant::now();
    while !std::fs::read_to_string(format!("/proc/{controller}/stat")).unwrap().contains(") T ") {
        assert!(t.elapsed() < Duration::from_secs(5), "the controller did not stop");
        std::thread::sleep(Duration::from_millis(1));
    }
    let share = idle_share(plant);
    unsafe { libc::kill(controller, libc::SIGCONT) };
    println!("lockstep plant with its controller stopped: {:.2} % of a CPU", share * 100.0);
    assert!(share < 0.10, "the waiting plant used {:.0} % of a CPU", share * 100.0);
    let out = launch.wait(Duration::from_secs(120));
    ok(&out, "the lockstep launch after SIGCONT");
    let report = read_json(&inst.path("run/controller_report.json"));
    assert_eq!(report["cycles"], 60_000, "every period answered: {report:#}");
    // The verdict's reference, computed by the logger while the run went on (and reused by
    // launch), is `simulate`'s of the same scenario.
    let figures = &read_json(&inst.path("run/logger_report.json"))["verdict_figures"];
    let o = flexjoint(&["simulate", "--duration", "60", "--json"]);
    ok(&o, "simulate");
    let sim: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(figures["reference"]["rms_e_nm"], sim["rms_e"], "{figures:#}");
}
