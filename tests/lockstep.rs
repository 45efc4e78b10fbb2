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
