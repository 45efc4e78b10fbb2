//! The arm in `simulate` (issue #18): the two-link arm against the hand calculation, gravity
//! compensation holding a pose, the free swing conserving energy, the set-up errors naming the
//! key, and the PD vs PD+DOB study on the 7-joint Panda (docs/ARM.md §8, whose table this test
//! prints with `--nocapture`).

use flexjoint_common::config::{ArmScenario, Config, ControlMode};
use flexjoint_sim::arm::{StepResponse, step_response};
use flexjoint_sim::setup::{SetupError, load_arm};
use flexjoint_sim::simulate;
use std::path::Path;

fn preset(name: &str) -> Config {
    Config::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config").join(name)).unwrap()
}

const G: f64 = 9.81;

/// The two-link arm's g(q) by hand (config/two-link.toml's comment).
fn two_link_gravity(q: [f64; 2]) -> [f64; 2] {
    [G * (q[0].cos() + 0.25 * (q[0] + q[1]).cos()), 0.25 * G * (q[0] + q[1]).cos()]
}

#[test]
fn two_link_gravity_comp_starts_in_the_hand_computed_equilibrium_and_holds_it() {
    let q0 = [0.3, 0.6];
    let mut cfg = preset("two-link.toml");
    cfg.scenario.initial_link_angles_rad = q0.to_vec();
    cfg.controller.mode = ControlMode::PdDobFf;
    let r = simulate(&cfg).unwrap();
    assert!(r.safety_stop.is_none(), "{:?}", r.safety_stop);
    let tr = &r.trace;
    let g = two_link_gravity(q0);
    // The springs carry gravity at the start: tau(0) = g(q0), by hand.
    for (i, &gi) in g.iter().enumerate() {
        assert!((tr.tau_nm[i] - gi).abs() < 1e-9 * gi.abs(), "joint {}: {} vs {gi}", i + 1, tr.tau_nm[i]);
        // The first command is the holding torque g_i / n_i: u = (an/b) tau_d (feedforward), the DOB's
        // steady state d_hat = (an/b) tau - tau/n, so tau_m = u - d_hat = tau/n.
        assert!((tr.tau_m_nm[i] - gi / 100.0).abs() < 1e-9, "joint {}: tau_m {}", i + 1, tr.tau_m_nm[i]);
    }
    // The nominal link inertias are M_ii at the nominal pose q0, by hand.
    let m11 = 0.5075 + 0.25 * q0[1].cos();
    assert!(
        (r.nominal_link_inertias_kgm2[0] - m11).abs() < 1e-12
            && (r.nominal_link_inertias_kgm2[1] - 0.0825).abs() < 1e-12
    );
    // It holds the pose: over 2 s every link stays within 1e-9 rad/s (measured: 0 to rounding;
    // the controller's model is the plant's, and the start is the exact equilibrium).
    let max_dq = r.joint_metrics.iter().map(|m| m.max_abs_dq).fold(0.0, f64::max);
    assert!(max_dq < 1e-9, "{max_dq}");
}

#[test]
fn two_link_gravity_comp_with_the_dob_holds_against_a_motor_load_that_pd_does_not() {
    // A constant load of 2e-3 Nm on each motor shaft: 0.2 Nm at the link (1.7 % of g1 at q0),
    // not in the controller's model. The DOB estimates and cancels it; PD alone leaves it (and its
    // own static error 1/(1 + n Kp) of g) to move the floating arm.
    let run = |mode| {
        let mut cfg = preset("two-link.toml");
        cfg.scenario.initial_link_angles_rad = vec![0.3, 0.6];
        cfg.controller.mode = mode;
        for j in &mut cfg.arm.as_mut().unwrap().joints {
            j.disturbance_offset_nm = 2e-3;
        }
        let r = simulate(&cfg).unwrap();
        assert!(r.safety_stop.is_none(), "{mode}: {:?}", r.safety_stop);
        r.joint_metrics.iter().map(|m| m.max_abs_dq).fold(0.0, f64::max)
    };
    let (pd, ff) = (run(ControlMode::Pd), run(ControlMode::PdDobFf));
    println!("two-link, motor load 2e-3 Nm: max |q'| over 0.5..2 s: pd {pd:.4}, pd+dob+ff {ff:.5} rad/s");
    // Measured: pd 1.80 rad/s, pd+dob+ff 9e-5 rad/s (what is left is the DOB's Q31 converging on
    // the load, which starts at t = 0). Bounds: ~10x and ~3x away from the measurements.
    assert!(ff < 1e-3, "pd+dob+ff: {ff}");
    assert!(pd > 0.5 && pd > 100.0 * ff, "pd {pd} vs pd+dob+ff {ff}");
}

#[test]
fn the_free_swing_conserves_energy() {
    // Two-link, released at rest with unloaded springs from (0.3, 0.6), no damping, zero torque:
    // 1 s of swinging through the whole workspace (the angle limit is lifted for it).
    let mut cfg = preset("two-link.toml");
    cfg.scenario.arm_scenario = ArmScenario::Free;
    cfg.scenario.initial_link_angles_rad = vec![0.3, 0.6];
    cfg.scenario.duration_s = 1.0;
    cfg.plant.link_angle_limit_rad = 100.0;
    let r = simulate(&cfg).unwrap();
    assert!(r.safety_stop.is_none(), "{:?}", r.safety_stop);
    let tr = &r.trace;
    assert!(tr.tau_m_nm.iter().all(|&t| t == 0.0));
    let (e0, peak_speed) = (tr.energy_j[0], r.joint_metrics.iter().map(|m| m.max_abs_dq).fold(0.0, f64::max));
    let drift = tr.energy_j.iter().map(|e| (e - e0).abs()).fold(0.0, f64::max);
    // Scale: the potential energy it swings through, m g (height range) ~ 3 kg g 1 m = 29 J.
    println!("free swing: E0 {e0:.6} J, max |E - E0| {drift:.3e} J, peak |q'| {peak_speed:.2} rad/s");
    assert!(peak_speed > 3.0, "it did swing: {peak_speed}");
    // Measured 7.0e-10 J (RK4 at h = 100 us, 10 000 steps); bound 100x.
    assert!(drift < 1e-7, "{drift}");
    // With damping on one joint the energy can only fall.
    cfg.arm.as_mut().unwrap().joints[1].link_damping_nms_per_rad = 0.05;
    let d = simulate(&cfg).unwrap();
    let e = &d.trace.energy_j;
    assert!(
        e.windows(2).all(|w| w[1] <= w[0] + 1e-9) && e[e.len() - 1] < e[0] - 1e-3,
        "{} -> {}",
        e[0],
        e[e.len() - 1]
    );
}

#[test]
fn set_up_errors_name_the_key() {
    let mut cfg = preset("two-link.toml");
    cfg.arm.as_mut().unwrap().urdf.push_str(".missing");
    let e = load_arm(&cfg).unwrap_err();
    assert!(matches!(e, SetupError::Urdf { key: "arm.urdf", .. }) && e.to_string().contains("`arm.urdf`"), "{e}");
    let mut cfg = preset("two-link.toml");
    cfg.arm.as_mut().unwrap().tip_link = "link7".into();
    assert_eq!(load_arm(&cfg).unwrap_err().key(), "arm.tip_link");
    let mut cfg = preset("panda-step.toml");
    cfg.arm.as_mut().unwrap().joints.pop();
    cfg.scenario.initial_link_angles_rad.pop();
    cfg.scenario.arm_step_joint = None;
    let e = load_arm(&cfg).unwrap_err();
    assert_eq!(e.key(), "arm.joint");
    assert!(e.to_string().contains("6 [[arm.joint]] tables") && e.to_string().contains("7 revolute joints"), "{e}");
    // A tip inside the chain makes it shorter: then 4 tables are right.
    let mut cfg = preset("panda-step.toml");
    let arm = cfg.arm.as_mut().unwrap();
    arm.tip_link = "panda_link4".into();
    arm.joints.truncate(4);
    cfg.scenario.initial_link_angles_rad.truncate(4);
    assert_eq!(load_arm(&cfg).unwrap().0.dof(), 4);
}

/// The PD vs PD+DOB study (docs/ARM.md §8): the Panda in gravity-comp at its ready pose, a 1 Nm
/// step on joint 4 at 0.1 s, 300 ms after it; each mode run with and without the step.
fn panda_study(mode: ControlMode) -> (Vec<StepResponse>, f64, f64) {
    let mut cfg = preset("panda-step.toml");
    // Under pd+dob the sagging wrist passes joint 6's URDF velocity limit at 0.13 s (a safety stop
    // when enforced, as by default): the laws are compared over the same 300 ms without them.
    cfg.arm.as_mut().unwrap().enforce_urdf_limits = false;
    cfg.controller.mode = mode;
    cfg.scenario.step_nm = 1.0;
    cfg.scenario.arm_step_joint = Some(4);
    cfg.scenario.arm_step_time_s = 0.1;
    cfg.scenario.duration_s = 0.4;
    let with = simulate(&cfg).unwrap();
    cfg.scenario.arm_step_joint = None;
    let without = simulate(&cfg).unwrap();
    assert!(with.safety_stop.is_none() && without.safety_stop.is_none(), "{mode}");
    // Without the step: how well the pose is held (static error of joint 4, drift).
    let tr = &without.trace;
    let last = tr.len() - 1;
    let hold_e4 = tr.tau_d_nm[last * 7 + 3] - tr.tau_nm[last * 7 + 3];
    let hold_dq = (0..7).map(|i| tr.dq_rad_s[last * 7 + i].abs()).fold(0.0, f64::max);
    (step_response(&with.trace, &without.trace, 0.1, 0.4), hold_e4, hold_dq)
}

/// The gravity predicted at q + T q' (the default, `arm.predict_gravity`, computed off the
/// sample-to-command path) against the exact g(q_k) of each sample, on the §8 study in every
/// mode: the tracking errors agree to 1e-4 of their own rms (measured: 3e-6 and less).
#[test]
fn predicted_gravity_changes_the_panda_study_by_a_small_fraction() {
    for mode in [ControlMode::Pd, ControlMode::PdDob, ControlMode::PdDobFf] {
        let run = |predict: bool| {
            let mut cfg = preset("panda-step.toml");
            let arm = cfg.arm.as_mut().unwrap();
            arm.enforce_urdf_limits = false;
            arm.predict_gravity = predict;
            cfg.controller.mode = mode;
            cfg.scenario.arm_step_joint = Some(4);
            cfg.scenario.arm_step_time_s = 0.1;
            cfg.scenario.duration_s = 0.4;
            simulate(&cfg).unwrap().trace
        };
        let (p, x) = (run(true), run(false));
        // Gravity used: tau_d minus the step, per sample and joint.
        let dg = p.tau_d_nm.iter().zip(&x.tau_d_nm).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        let de: Vec<f64> =
            (0..p.tau_nm.len()).map(|k| (p.tau_d_nm[k] - p.tau_nm[k]) - (x.tau_d_nm[k] - x.tau_nm[k])).collect();
        let e_rms = ((0..x.tau_nm.len()).map(|k| (x.tau_d_nm[k] - x.tau_nm[k]).powi(2)).sum::<f64>()
            / x.tau_nm.len() as f64)
            .sqrt();
        let de_rms = (de.iter().map(|d| d * d).sum::<f64>() / de.len() as f64).sqrt();
        let dq = p.q_rad.iter().zip(&x.q_rad).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        println!(
            "{mode}: predicted vs exact gravity: max |Δτd| {dg:.2e} Nm, rms Δe {de_rms:.2e} Nm (rms e {e_rms:.3} Nm), max |Δq| {dq:.2e} rad"
        );
        assert!(de_rms < 1e-4 * e_rms, "{mode}: rms Δe {de_rms} vs rms e {e_rms} Nm");
        assert!(dg > 0.0, "{mode}: the default predicts");
    }
}

#[test]
fn panda_pd_dob_vs_pd_on_a_torque_step_in_gravity_comp() {
    let modes = [ControlMode::Pd, ControlMode::PdDob, ControlMode::PdDobFf];
    let runs: Vec<_> = modes.iter().map(|&m| panda_study(m)).collect();
    println!("Panda, gravity-comp at the ready pose, 1 Nm step on joint 4 at 0.1 s, 0.1 <= t < 0.4 s:");
    println!("| joint | {} |", modes.map(|m| format!("{m}: rms Δe / max Δe / rms Δc [Nm]")).join(" | "));
    println!("|---|---|---|---|");
    for i in 0..7 {
        let cell = |r: &StepResponse| format!("{:.4} / {:.4} / {:.4}", r.rms_de, r.max_abs_de, r.rms_dcoupling);
        println!("| {} | {} |", i + 1, runs.iter().map(|(s, _, _)| cell(&s[i])).collect::<Vec<_>>().join(" | "));
    }
    for ((_, e4, dq), m) in runs.iter().zip(modes) {
        println!("{m}: without the step, at 0.4 s: e4 = {e4:.4} Nm, max |q'| = {dq:.4} rad/s");
    }
    let (pd, dob, ff) = (&runs[0].0, &runs[1].0, &runs[2].0);
    // The stepped joint's tracking error after the step (rms Δe of joint 4). Measured:
    // pd 0.1834, pd+dob 0.1485 (0.81x), pd+dob+ff 0.0767 (0.42x) Nm. Bounds: 0.9x and 0.5x, i.e.
    // half the measured gain (the 1 Nm jump of e at the first sample is in all three, ~0.058 Nm of
    // the rms, so the ratios cannot get far below 0.3).
    assert!(dob[3].rms_de < 0.9 * pd[3].rms_de, "pd+dob {} vs pd {}", dob[3].rms_de, pd[3].rms_de);
    assert!(ff[3].rms_de < 0.5 * pd[3].rms_de, "pd+dob+ff {} vs pd {}", ff[3].rms_de, pd[3].rms_de);
    // The coupling the step puts on the other joints, per unit of coupling torque (rms Δe / rms Δc):
    // with the DOB and its nominal inverse every other joint rejects it better than under PD
    // (measured 5x to 14x better); bound: 2x on every joint.
    for i in [0, 1, 2, 4, 5, 6] {
        let (rp, rf) = (pd[i].rms_de / pd[i].rms_dcoupling, ff[i].rms_de / ff[i].rms_dcoupling);
        assert!(rf < 0.5 * rp, "joint {}: pd+dob+ff {rf} vs pd {rp}", i + 1);
    }
    // The holding: pd+dob+ff holds the pose (the feedforward gives the DOB loop the nominal
    // plant's DC inverse); pd and pd+dob leave a static error (1/(1 + n Kp) and an/(an + Kp b)
    // of g) under which the floating arm sags. Measured |e4| at 0.4 s: pd 1.74, pd+dob 2.56,
    // pd+dob+ff < 1e-9 Nm.
    assert!(runs[2].1.abs() < 1e-6 && runs[2].2 < 1e-6, "{:?}", (runs[2].1, runs[2].2));
    assert!(runs[0].1.abs() > 0.5 && runs[1].1.abs() > 0.5);
}

/// The command watchdog's safe state for an arm: with the motor brakes engaged the Panda stays up
/// on its loaded springs (the motors held, the links swinging a little, no energy gained), while
/// zero motor torque alone lets it fall onto a limit (why the arm's watchdog brakes).
#[test]
fn braked_motors_keep_the_panda_up_where_zero_torque_lets_it_fall() {
    use flexjoint_sim::arm::ArmPlant;
    let cfg = preset("panda-step.toml");
    let (model, joints) = load_arm(&cfg).unwrap();
    let start = ArmPlant::new(&cfg, model, joints).unwrap();
    let q0 = start.state().q_rad.clone();

    let mut braked = start.clone();
    // Some motion first: a kick of every motor for 20 ms, then the brakes.
    let kick: Vec<f64> = braked.applied_torques().iter().map(|t| t * 1.05).collect();
    braked.apply(&kick);
    braked.advance(0.02);
    braked.engage_brakes();
    assert!(braked.brakes_engaged());
    let theta = braked.state().theta_rad.clone();
    let e0 = braked.energy_j();
    for _ in 0..1000 {
        braked.advance(1e-3);
        assert!(braked.safety_stop().is_none(), "{:?}", braked.safety_stop());
    }
    assert_eq!(braked.state().theta_rad, theta, "the braked shafts did not move");
    let drift = braked.state().q_rad.iter().zip(&q0).map(|(q, a)| (q - a).abs()).fold(0.0, f64::max);
    assert!(drift < 0.01, "links moved {drift} rad with the brakes on");
    let e1 = braked.energy_j();
    assert!((e1 - e0).abs() < 1e-6 * e0.abs().max(1.0), "energy {e0} -> {e1} J with the motors held, no damping");
    // The next command releases them.
    braked.apply(&kick);
    assert!(!braked.brakes_engaged());

    let mut unbraked = start;
    unbraked.apply(&[0.0; 7]);
    for _ in 0..1000 {
        unbraked.advance(1e-3);
    }
    assert!(unbraked.safety_stop().is_some(), "with zero torque the floating arm falls onto a limit");
}

/// The one plant's rule for a controller that lost its sensor, on an arm: a command flagged
/// `STALE_SENSOR` engages the motor brakes (the arm's safe state), whatever torques it carries; the
/// next plain command releases them and is applied.
#[test]
fn a_stale_sensor_command_brakes_the_arm_and_the_next_command_releases_it() {
    use flexjoint_common::samples::{MotorCommand, command_flags, per_joint};
    use flexjoint_plant_sim::Plant;
    use flexjoint_sim::arm::ArmPlant;
    let cfg = preset("panda-step.toml");
    let (model, joints) = load_arm(&cfg).unwrap();
    let mut p = Plant::new(ArmPlant::new(&cfg, model, joints).unwrap());
    let hold: Vec<f64> = p.model().applied_torques().to_vec();
    let command = |seq: u64, flags: u64, tau: &[f64]| MotorCommand {
        seq,
        flags,
        joint_count: 7,
        tau_m_nm: per_joint(tau),
        ..MotorCommand::default()
    };
    assert!(p.apply(&command(0, 0, &hold), 0));
    assert!(p.apply(&command(1, command_flags::STALE_SENSOR, &[3.0; 7]), 0));
    assert!(p.model().brakes_engaged(), "a stale-sensor command is the request for the safe state");
    assert!(p.model().applied_torques().iter().all(|&t| t == 0.0), "not the 3 Nm it carries");
    assert!(p.safe_state().starts_with("motor brakes"), "{}", p.safe_state());
    assert!(p.apply(&command(2, 0, &hold), 0));
    assert!(!p.model().brakes_engaged());
    assert_eq!(p.model().applied_torques(), &hold[..]);
}

/// The URDF's effort bounds each motor at effort / n (Panda: 87 Nm on joints 1-4, 12 Nm on 5-7,
/// n = 100), in the plant and in the controller; with the URDF limits off, only
/// `plant.motor_torque_limit_nm` does.
#[test]
fn the_urdf_effort_bounds_each_motor_at_effort_over_the_gear_ratio() {
    use flexjoint_controller::arm::motor_torque_limits_nm;
    use flexjoint_sim::arm::ArmPlant;
    let mut cfg = preset("panda-step.toml");
    let (model, joints) = load_arm(&cfg).unwrap();
    let expected = [0.87, 0.87, 0.87, 0.87, 0.12, 0.12, 0.12];
    let limits = motor_torque_limits_nm(&cfg, cfg.plant.motor_torque_limit_nm, &model);
    assert!(limits.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-12), "{limits:?}");
    let mut plant = ArmPlant::new(&cfg, model.clone(), joints.clone()).unwrap();
    plant.apply(&[5.0, -5.0, 0.5, 5.0, 5.0, -0.05, -5.0]);
    let applied = plant.applied_torques().to_vec();
    let want = [0.87, -0.87, 0.5, 0.87, 0.12, -0.05, -0.12];
    assert!(applied.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12), "{applied:?}");
    cfg.arm.as_mut().unwrap().enforce_urdf_limits = false;
    let limit = cfg.plant.motor_torque_limit_nm;
    assert!(motor_torque_limits_nm(&cfg, limit, &model).iter().all(|&l| l == limit));
    let mut plant = ArmPlant::new(&cfg, model, joints).unwrap();
    plant.apply(&[5.0; 7]);
    assert!(plant.applied_torques().iter().all(|&t| t == 5.0f64.min(limit)));
}

/// The Panda's torque step (joint 4, 1 Nm at 0.5 s) with the controller away for `hold_ms` from
/// 0.75 s, the last command held, and the motor brakes engaged from `brake_after_ms` of silence
/// on (the plant's command watchdog) if given. Returns joint 4's rms and peak |e| over t >= 0.5 s.
fn panda_step_with_an_outage(hold_ms: usize, brake_after_ms: Option<usize>) -> (f64, f64) {
    use flexjoint_controller::{ControlCycle, JointsInput};
    use flexjoint_sim::arm::ArmPlant;
    let cfg = preset("panda-step.toml");
    let (model, joints) = load_arm(&cfg).unwrap();
    let mut controller = ControlCycle::arm(&cfg, model.clone());
    let mut plant = ArmPlant::new(&cfg, model, joints).unwrap();
    let (mut tau, mut tau_m) = (vec![0.0; 7], vec![0.0; 7]);
    let (mut sum, mut count, mut peak) = (0.0, 0, 0.0f64);
    for k in 0..cfg.cycles() as usize {
        let t = plant.time_s();
        plant.read_torques(&mut tau);
        let silent_ms = k.checked_sub(750).filter(|&s| s < hold_ms);
        if silent_ms.is_none() {
            let x = plant.state();
            let input = JointsInput {
                t_s: t,
                tau_nm: &tau,
                link_angle_rad: &x.q_rad,
                link_velocity_rad_s: &x.q_dot_rad_per_s,
                motor_velocity_rad_s: &x.theta_dot_rad_per_s,
            };
            let out = controller.step(&input);
            tau_m.iter_mut().zip(out).for_each(|(m, o)| *m = o.tau_m);
            controller.prepare_next();
            plant.apply(&tau_m); // releases the brakes, if engaged
        } else if brake_after_ms.is_some_and(|b| silent_ms >= Some(b)) && !plant.brakes_engaged() {
            plant.engage_brakes();
        }
        if t >= 0.5 {
            // e = tau_d - tau, with the reference of the controller's last cycle during the outage.
            let e = controller.outputs()[3].tau_d - tau[3];
            sum += e * e;
            count += 1;
            peak = peak.max(e.abs());
        }
        plant.advance(cfg.timing.period_s);
    }
    ((sum / count as f64).sqrt(), peak)
}

/// Why a machine stall ruins a real-time Panda run (tests/arm_launch.rs runs again when one
/// hits): holding the last command for 10 ms barely moves the step's tracking, but the plant's
/// command watchdog (5 ms) brakes the motors of a moving arm, and the links wind the springs up:
/// tens of Nm of torque error, what the stack showed after a 5 ms stall.
#[test]
fn a_held_command_costs_the_panda_step_little_and_the_watchdogs_brakes_cost_tens_of_nm() {
    let (rms0, peak0) = panda_step_with_an_outage(0, None);
    let (rms_held, peak_held) = panda_step_with_an_outage(10, None);
    let (rms_braked, peak_braked) = panda_step_with_an_outage(10, Some(5));
    println!(
        "joint 4 rms/peak e: {rms0:.4}/{peak0:.3} Nm; held 10 ms {rms_held:.4}/{peak_held:.3}; braked {rms_braked:.4}/{peak_braked:.3}"
    );
    assert!((rms_held - rms0).abs() < 0.05 * rms0, "held: {rms_held} vs {rms0} Nm");
    assert!(peak_braked > 10.0 && rms_braked > 10.0 * rms0, "braked: {rms_braked} rms, {peak_braked} peak");
}

/// `[plant]`'s sensor imperfections on an arm: every joint's torque sensor reads the true torque
/// plus Gaussian noise of the configured std (zero mean), both encoders of every joint read whole
/// counts at or below the truth, the velocities pass; the same seed gives the same run; the
/// tracking error is the noise's size, and the floating arm drifts (nothing holds its position).
#[test]
fn an_arms_sensors_add_the_configured_noise_and_counts_on_every_joint() {
    use flexjoint_common::samples::JointSensorSample;
    use flexjoint_plant_sim::PlantModel;
    use flexjoint_sim::arm::ArmPlant;
    let (sigma, counts) = (0.02, 4096u32);
    let step = std::f64::consts::TAU / f64::from(counts);
    let mut cfg = preset("two-link.toml");
    cfg.scenario.initial_link_angles_rad = vec![0.3, 0.6];
    cfg.controller.mode = ControlMode::PdDobFf;
    cfg.plant.torque_noise_std_nm = sigma;
    cfg.plant.encoder_counts_per_rev = counts;
    cfg.validate().unwrap();
    let (model, joints) = load_arm(&cfg).unwrap();
    let mut plant = ArmPlant::new(&cfg, model, joints).unwrap();
    let (mut r, mut truth) = (JointSensorSample::default(), [0.0; 2]);
    plant.read_torques(&mut truth);
    let x = plant.state().clone();
    let n = 20_000;
    let mut dev = [Vec::new(), Vec::new()];
    for _ in 0..n {
        plant.read_sensors(&mut r);
        for i in 0..2 {
            dev[i].push(r.tau_nm[i] - truth[i]);
            for (read, true_angle) in [(r.link_angle_rad[i], x.q_rad[i]), (r.motor_angle_rad[i], x.theta_rad[i])] {
                let k = read / step;
                assert!((k - k.round()).abs() < 1e-6, "joint {}: {read} is not a whole count", i + 1);
                assert!(read <= true_angle && true_angle - read < step, "joint {}: {read} vs {true_angle}", i + 1);
            }
            assert_eq!(r.link_velocity_rad_s[i], x.q_dot_rad_per_s[i]);
            assert_eq!(r.motor_velocity_rad_s[i], x.theta_dot_rad_per_s[i]);
        }
    }
    for (i, d) in dev.iter().enumerate() {
        let mean = d.iter().sum::<f64>() / n as f64;
        let std = (d.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        // Standard errors: sigma/sqrt(n) = 1.4e-4 on the mean, sigma/sqrt(2n) = 1e-4 on the std.
        assert!(mean.abs() < 1e-3 && (std - sigma).abs() < 1e-3, "joint {}: mean {mean}, std {std}", i + 1);
    }
    let corr = dev[0].iter().zip(&dev[1]).map(|(a, b)| a * b).sum::<f64>() / (n as f64 * sigma * sigma);
    assert!(corr.abs() < 0.05, "the two joints' noise correlates: {corr}");

    let a = simulate(&cfg).unwrap();
    assert_eq!(a.trace.tau_nm, simulate(&cfg).unwrap().trace.tau_nm, "same seed, same run");
    let mut other = cfg.clone();
    other.plant.noise_seed += 1;
    assert_ne!(a.trace.tau_nm, simulate(&other).unwrap().trace.tau_nm, "another seed, other noise");
    assert!(a.safety_stop.is_none(), "{:?}", a.safety_stop);
    let max_dq = a.joint_metrics.iter().map(|m| m.max_abs_dq).fold(0.0, f64::max);
    let rms_e: Vec<f64> = a.joint_metrics.iter().map(|m| m.tracking.rms_e.unwrap()).collect();
    println!("two-link on noisy sensors (0.02 Nm, 4096 counts): rms e {rms_e:?} Nm, max |q'| {max_dq:.4} rad/s");
    // e = tau_d - tau as measured: the noise itself (sigma) plus what the loop lets through of it
    // and of the quantised gravity (measured: 0.0222, 0.0224 Nm).
    assert!(rms_e.iter().all(|&e| e > sigma && e < 1.5 * sigma), "rms e {rms_e:?} against sigma {sigma}");
    // In gravity-comp nothing holds the links' positions: the torque the loop lets through of the
    // noise, and the gravity of the quantised angles (floor: half a count low on average), accelerate
    // the floating arm, so it drifts, where on ideal sensors it stays at rest (the test above).
    // Measured over 0.5-2 s: max |q'| 0.13 rad/s; noise alone 0.05, counts alone 0.09.
    assert!(max_dq > 1e-3 && max_dq < 0.5, "max |q'| {max_dq} rad/s");
}

/// What each joint's DOB estimates on the arm, from the physics: with the link equation
/// M_ii q''_i = tau_i - g_i - c_i (c_i: the other joints' inertial and Coriolis torques, the
/// trace's `coupling_nm`), the motor side (2') and tau = K (theta/n - q), the joint torque obeys
/// tau'' = b (tau_m + d) - a_n tau, the nominal plant of eq. (8) with J_n, for the input-equivalent
/// disturbance
///   d = -rho_m + n J_m [ (g + c) / M_ii(q) + tau (1/J_n - 1/M_ii(q)) ].
/// The DOB's estimate is Q31 of it: d_hat = Q (Pn^-1 tau - tau_m) = Q d. Checked on the §8 study
/// (1 Nm step on joint 4, pd+dob+ff): d from the plant's trace, filtered here by a continuous
/// Q31 (RK4, 10 substeps a period), against the controller's discrete d_hat.
#[test]
#[allow(clippy::needless_range_loop)] // k and i index the trace, d and the joints alike
fn each_joints_dob_estimates_q31_of_its_coupling_and_gravity_as_derived() {
    let mut cfg = preset("panda-step.toml");
    cfg.arm.as_mut().unwrap().enforce_urdf_limits = false;
    cfg.scenario.step_nm = 1.0;
    cfg.scenario.arm_step_joint = Some(4);
    cfg.scenario.arm_step_time_s = 0.1;
    cfg.scenario.duration_s = 0.4;
    let r = simulate(&cfg).unwrap();
    assert!(r.safety_stop.is_none(), "{:?}", r.safety_stop);
    let (model, _) = load_arm(&cfg).unwrap();
    let mut ws = model.workspace();
    let tr = &r.trace;
    let (n, steps, period) = (7, tr.len(), cfg.timing.period_s);
    let joints = &cfg.arm.as_ref().unwrap().joints;
    // d_k per joint from the trace (motor loads are zero in the preset: rho_m = 0).
    let mut d = vec![vec![0.0; steps]; n];
    let mut g = vec![0.0; n];
    for k in 0..steps {
        let q = &tr.q_rad[k * n..(k + 1) * n];
        model.gravity_torques(&mut ws, q, &mut g);
        let m = model.mass_matrix(&mut ws, q).clone();
        for i in 0..n {
            let (nj, jm, jn) = (joints[i].gear_ratio, joints[i].motor_inertia_kgm2, r.nominal_link_inertias_kgm2[i]);
            let (tau, c, mii) = (tr.tau_nm[k * n + i], tr.coupling_nm[k * n + i], m[(i, i)]);
            d[i][k] = nj * jm * ((g[i] + c) / mii + tau * (1.0 / jn - 1.0 / mii));
            // The plant's truth records the same d (`disturbance_equiv_nm`, what report --plot
            // draws d_hat against).
            let recorded = tr.d_nm[k * n + i];
            assert!(
                (recorded - d[i][k]).abs() <= 1e-9 * d[i][k].abs().max(1.0),
                "joint {}, sample {k}: truth {recorded} vs {}",
                i + 1,
                d[i][k]
            );
        }
    }
    // Continuous Q31 = (3 p^2 s + p^3) / (s + p)^3, p = 1/fc, started at its steady state, driven
    // by d interpolated linearly between samples.
    for i in 0..n {
        let p = 1.0 / joints[i].q_filter_time_constant_s.unwrap_or(cfg.controller.q_filter_time_constant_s);
        let deriv = |x: [f64; 3], u: f64| [x[1], x[2], u - p * p * p * x[0] - 3.0 * p * p * x[1] - 3.0 * p * x[2]];
        let mut x = [d[i][0] / (p * p * p), 0.0, 0.0];
        let (mut worst, mut moved) = (0.0f64, 0.0f64);
        for k in 0..steps {
            let y = p * p * p * x[0] + 3.0 * p * p * x[1];
            let d_hat = tr.d_hat_nm[k * n + i];
            worst = worst.max((d_hat - y).abs());
            moved = moved.max((y - d[i][0]).abs());
            if k + 1 < steps {
                let h = period / 10.0;
                for s in 0..10 {
                    let u = |f: f64| d[i][k] + (d[i][k + 1] - d[i][k]) * f;
                    let (f0, f1) = (s as f64 / 10.0, (s as f64 + 0.5) / 10.0);
                    let f2 = (s as f64 + 1.0) / 10.0;
                    let add = |a: [f64; 3], b: [f64; 3], c: f64| [a[0] + b[0] * c, a[1] + b[1] * c, a[2] + b[2] * c];
                    let k1 = deriv(x, u(f0));
                    let k2 = deriv(add(x, k1, h / 2.0), u(f1));
                    let k3 = deriv(add(x, k2, h / 2.0), u(f1));
                    let k4 = deriv(add(x, k3, h), u(f2));
                    for j in 0..3 {
                        x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
                    }
                }
            }
        }
        println!("joint {}: |d_hat - Q31 d| <= {worst:.3e} Nm, Q31 d moved {moved:.3e} Nm", i + 1);
        // Measured: 0.08-1.1 % of how far Q31 d moved on the six other joints, 4.1 % on the
        // stepped joint 4 (the discrete DOB holds tau constant over a period, and tau moves most
        // there). Without the M_ii(q) terms (J_n for M_ii) joints 1, 2, 3 and 5 are off by 3-8 %.
        let bound = if i == 3 { 0.05 } else { 0.02 };
        assert!(worst < bound * moved, "joint {}: d_hat off Q31 d by {worst} Nm of {moved} Nm", i + 1);
        assert!(moved > 2e-4, "joint {}: the step moved d by only {moved} Nm (nothing checked)", i + 1);
    }
}
