//! The arm does a robot's job (issue #28) in `simulate`, judged by facts from outside the code:
//! - a 10 cm minimum-jerk Cartesian move of the Panda's flange in 2 s ends, 1 s later, within 1 mm
//!   of its target (start + move, by forward kinematics of the start pose);
//! - a push whose reference lies 2 cm beyond a plane of stiffness k_e = 5000 N/m, with K_x = 500
//!   N/m, holds the contact force of the two springs in series, K_x k_e / (K_x + k_e) · 2 cm, within
//!   2 %;
//! - a joint-space hold keeps the start pose, and a joint move ends at its target.
//!
//! Asserted under PD+DOB+FF (the preset's law), with the PD+DOB and PD figures printed beside them
//! (`--nocapture`; docs/ARM.md §12's table).

use flexjoint_arm::{ArmModel, Chain};
use flexjoint_common::config::{ArmScenario, Config, ContactParams, ControlMode};
use flexjoint_sim::simulate;
use nalgebra::Vector3;
use std::path::Path;

fn panda() -> Config {
    Config::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/panda.toml")).unwrap()
}

/// The flange at the start pose, by the model's forward kinematics.
fn start_tip(cfg: &Config) -> Vector3<f64> {
    let arm = cfg.arm.as_ref().unwrap();
    let model = ArmModel::from_urdf_file(&arm.urdf, &Chain::ToTip(arm.tip_link.clone())).unwrap();
    model.tip_pose(&mut model.workspace(), &cfg.nominal_pose_rad()).pos
}

/// Mean of the CSV tip columns over t0 <= t < t1: (tip, reference, |F|).
fn mean_tip(r: &flexjoint_sim::SimResult, t0: f64, t1: f64) -> (Vector3<f64>, Vector3<f64>, f64) {
    let tr = &r.trace;
    let ks: Vec<usize> = (0..tr.len()).filter(|&k| tr.t_s[k] >= t0 - 1e-9 && tr.t_s[k] < t1).collect();
    let mut sums = (Vector3::zeros(), Vector3::zeros(), 0.0);
    for &k in &ks {
        sums.0 += Vector3::from_row_slice(&tr.tip_m[3 * k..3 * k + 3]);
        sums.1 += Vector3::from_row_slice(&tr.tip_ref_m[3 * k..3 * k + 3]);
        sums.2 += tr.f_contact_n[k];
    }
    let n = ks.len() as f64;
    (sums.0 / n, sums.1 / n, sums.2 / n)
}

#[test]
fn a_10_cm_cartesian_move_in_2_s_ends_within_1_mm_of_its_target() {
    let mut cfg = panda();
    cfg.scenario.arm_scenario = ArmScenario::CartesianMove;
    cfg.scenario.tip_move_m = vec![0.0, 0.1, 0.0];
    (cfg.scenario.move_start_s, cfg.scenario.move_duration_s, cfg.scenario.duration_s) = (0.5, 2.0, 3.6);
    let target = start_tip(&cfg) + Vector3::new(0.0, 0.1, 0.0);
    for mode in [ControlMode::PdDobFf, ControlMode::PdDob, ControlMode::Pd] {
        cfg.controller.mode = mode;
        let r = simulate(&cfg).unwrap();
        assert!(r.safety_stop.is_none(), "{mode}: {:?}", r.safety_stop);
        // 1 s after the move's end (2.5 s): at 3.5 s.
        let k = r.trace.t_s.iter().position(|&t| t >= 3.5 - 1e-9).unwrap();
        let tip = Vector3::from_row_slice(&r.trace.tip_m[3 * k..3 * k + 3]);
        let reference = Vector3::from_row_slice(&r.trace.tip_ref_m[3 * k..3 * k + 3]);
        let err_mm = (tip - target).norm() * 1e3;
        let rms_e: Vec<String> =
            r.joint_metrics.iter().map(|j| format!("{:.3}", j.tracking.rms_e.unwrap_or(f64::NAN))).collect();
        println!(
            "cartesian move, {mode}: error at 3.5 s {err_mm:.3} mm; torque error rms per joint [Nm]: {}",
            rms_e.join(" ")
        );
        assert!((reference - target).norm() < 1e-12, "{mode}: the reference ends at the target");
        // PD and the paper's PD+DOB leave a static error of the torque loop (1/(1 + n Kp) and
        // an/(an + Kp b) of tau_d, docs/ARM.md §8), which the impedance's stiffness turns into a sag:
        // printed beside the asserted PD+DOB+FF.
        if mode == ControlMode::PdDobFf {
            assert!(err_mm < 1.0, "{mode}: {err_mm} mm from the target");
        }
    }
}

#[test]
fn a_push_2_cm_into_a_5000_n_per_m_plane_holds_the_series_springs_force() {
    let mut cfg = panda();
    let tip0 = start_tip(&cfg);
    // A floor 5 cm below the flange; the reference goes 7 cm down: 2 cm beyond the floor.
    let floor = tip0.z - 0.05;
    cfg.plant.contact = Some(ContactParams {
        point_m: [tip0.x, tip0.y, floor],
        normal: [0.0, 0.0, 1.0],
        stiffness_n_per_m: 5000.0,
        damping_ns_per_m: 50.0,
    });
    cfg.scenario.arm_scenario = ArmScenario::CartesianMove;
    cfg.scenario.tip_move_m = vec![0.0, 0.0, -0.07];
    (cfg.scenario.move_start_s, cfg.scenario.move_duration_s, cfg.scenario.duration_s) = (0.5, 2.0, 4.0);
    let k_x = 500.0;
    cfg.arm.as_mut().unwrap().cartesian.stiffness_n_per_m = k_x;
    cfg.validate().unwrap();
    // Springs in series: F = K_x (x_ref - x), x = floor - F / k_e, x_ref = floor - 0.02.
    let predicted = k_x * 5000.0 / (k_x + 5000.0) * 0.02;
    for mode in [ControlMode::PdDobFf, ControlMode::PdDob, ControlMode::Pd] {
        cfg.controller.mode = mode;
        let r = simulate(&cfg).unwrap();
        assert!(r.safety_stop.is_none(), "{mode}: {:?}", r.safety_stop);
        let (tip, reference, f) = mean_tip(&r, 3.5, 4.0);
        let rel = (f - predicted) / predicted;
        println!(
            "push, {mode}: contact force {f:.3} N vs {predicted:.3} N ({:+.2} %), tip {:.2} mm into the plane, apparent stiffness {:.1} N/m (commanded {k_x})",
            100.0 * rel,
            (floor - tip.z) * 1e3,
            f / (tip.z - reference.z)
        );
        if mode == ControlMode::PdDobFf {
            assert!(rel.abs() < 0.02, "{mode}: {f} N vs {predicted} N");
        }
        // The contact force is k_e times the penetration (the plane's own law, in the plant's truth).
        let pen = floor - tip.z;
        assert!((f - 5000.0 * pen).abs() < 1e-3 * f.max(1.0), "{mode}: F {f} N vs k pen {} N", 5000.0 * pen);
    }
}

#[test]
fn a_joint_hold_keeps_the_start_pose_and_a_joint_move_ends_at_its_target() {
    let mut cfg = panda();
    let k = [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0];
    for (j, k) in cfg.arm.as_mut().unwrap().joints.iter_mut().zip(k) {
        j.impedance_stiffness_nm_per_rad = Some(k);
    }
    cfg.scenario.tip_move_m.clear();
    cfg.scenario.arm_scenario = ArmScenario::Hold;
    cfg.scenario.duration_s = 2.0;
    let q0 = cfg.nominal_pose_rad();
    let r = simulate(&cfg).unwrap();
    assert!(r.safety_stop.is_none(), "{:?}", r.safety_stop);
    let last = r.trace.len() - 1;
    for (i, q) in q0.iter().enumerate() {
        let drift = (r.trace.q_rad[last * 7 + i] - q).abs();
        assert!(drift < 1e-3, "hold: joint {} drifted {drift} rad", i + 1);
    }
    let target: Vec<f64> = q0.iter().enumerate().map(|(i, q)| q + if i == 3 { 0.3 } else { 0.1 }).collect();
    cfg.scenario.arm_scenario = ArmScenario::JointMove;
    cfg.scenario.target_link_angles_rad = target.clone();
    cfg.scenario.duration_s = 3.6;
    let r = simulate(&cfg).unwrap();
    assert!(r.safety_stop.is_none(), "{:?}", r.safety_stop);
    let last = r.trace.len() - 1;
    for (i, t) in target.iter().enumerate() {
        let e = (r.trace.q_rad[last * 7 + i] - t).abs();
        println!("joint move, joint {}: {e:.2e} rad from the target", i + 1);
        assert!(e < 2e-3, "joint move: joint {} ends {e} rad from its target", i + 1);
    }
}
