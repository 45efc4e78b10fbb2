//! `flexjoint analyze` for an arm (issue #18): every joint as the paper's 1-DOF loop at the
//! nominal pose (`flexjoint_sim::analysis::arm_joint_loops`). Checked against the hand
//! calculation of the two-link arm (M_ii, ∂g_i/∂q_i), and its predictions against the nonlinear
//! N-joint simulation, a different code path: the drift rate of a link whose gravity compensation
//! leaves a net negative spring, and the gain margin of a joint's torque loop.

use flexjoint_common::config::{Config, ContactParams, ControlMode};
use flexjoint_controller::impedance::minimum_jerk;
use flexjoint_sim::analysis::{
    JointLoop, RulePose, analyze_loop, arm_joint_loops, arm_joint_loops_at, check_config_stability, check_loops,
    joint_delay_margin_s, rule_poses,
};
use flexjoint_sim::setup::load_arm;
use flexjoint_sim::simulate;
use std::path::Path;

fn preset(name: &str) -> Config {
    Config::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config").join(name)).unwrap()
}

const G: f64 = 9.81;

#[test]
fn two_link_joint_loops_have_the_hand_computed_inertia_and_gravity_slope() {
    let mut cfg = preset("two-link.toml");
    let q = [-0.9, 0.7];
    cfg.scenario.initial_link_angles_rad = q.to_vec();
    let (model, _) = load_arm(&cfg).unwrap();
    let loops = arm_joint_loops(&cfg, &model);
    // config/urdf/two-link.urdf's comment: M11 = 0.5075 + 0.25 cos q2, M22 = 0.0825,
    // g1 = g (cos q1 + 0.25 cos(q1 + q2)), g2 = 0.25 g cos(q1 + q2).
    let m = [0.5075 + 0.25 * q[1].cos(), 0.0825];
    // M12 = 0.0825 + 0.125 cos q2: with the other joint free, each is left M_ii - M12^2 / M_jj.
    let m12 = 0.0825 + 0.125 * q[1].cos();
    let articulated = [m[0] - m12 * m12 / m[1], m[1] - m12 * m12 / m[0]];
    let dg = [-G * (q[0].sin() + 0.25 * (q[0] + q[1]).sin()), -0.25 * G * (q[0] + q[1]).sin()];
    for i in 0..2 {
        let l = &loops[i];
        assert!((l.link_inertia_kgm2() - m[i]).abs() < 1e-12, "joint {i}: M_ii {} vs {}", l.link_inertia_kgm2(), m[i]);
        assert_eq!(l.nominal_link_inertia_kgm2(), l.link_inertia_kgm2(), "Jn defaults to M_ii");
        assert!(
            (l.articulated_inertia_kgm2 - articulated[i]).abs() < 1e-12,
            "joint {i}: articulated {} vs {}",
            l.articulated_inertia_kgm2,
            articulated[i]
        );
        assert_eq!(l.loops().count(), 2, "a coupled joint is checked with both inertias");
        assert!(
            (l.gravity_stiffness_nm_per_rad - dg[i]).abs() < 1e-7,
            "joint {i}: dg/dq {} vs {}",
            l.gravity_stiffness_nm_per_rad,
            dg[i]
        );
        assert_eq!(l.cfg.joint.gear_ratio, 100.0);
        assert_eq!(l.cfg.controller.kp, 0.2);
    }
    // A per-joint Jn is the controller's, the plant keeps M_ii.
    cfg.arm.as_mut().unwrap().joints[1].nominal_link_inertia_kgm2 = Some(0.1);
    let l = &arm_joint_loops(&cfg, &model)[1];
    assert_eq!((l.link_inertia_kgm2(), l.nominal_link_inertia_kgm2()), (0.0825, 0.1));
}

/// The two-link URDF cut after its first joint (`arm.tip_link = "link1"`: joint 2 locked at 0,
/// link 2 folded into link 1): one link of m = 3 kg, g1 = 1.25 g cos q1, M11 = 0.7575 kg m^2. One
/// joint has no coupling, so the per-joint analysis is the whole linearisation.
fn one_link(q0: f64, mode: ControlMode) -> Config {
    let mut cfg = preset("two-link.toml");
    let arm = cfg.arm.as_mut().unwrap();
    arm.tip_link = "link1".to_owned();
    arm.joints.truncate(1);
    arm.enforce_urdf_limits = false;
    cfg.scenario.initial_link_angles_rad = vec![q0];
    cfg.controller.mode = mode;
    cfg
}

/// Upright (q0 = π/2, g = 0: every law holds the pose exactly) gravity's slope is -1.25 g = -12.3
/// Nm/rad. The gravity compensation cancels it only as far as the torque loop's DC gain reaches 1;
/// what is left is a negative spring, and the link falls away as e^{λ1 t}. The analysis gives the
/// link pair's two real poles λ1 > 0 > λ2 (|z| = e^{λT}); after a step F at t_s the link's
/// velocity is, in the linear range, F (e^{λ1 τ} - e^{λ2 τ}) / (λ1 - λ2), τ = t - t_s. The
/// nonlinear simulation, excited by a 1 mNm step, must grow by the predicted ratio between τ = 2 s
/// and 4 s. (PD + DOB + feedforward leaves almost no residual spring, λ1 ≈ 0.02 1/s: too slow to
/// measure here; the gain-margin test below covers its torque loop's kind.)
#[test]
fn the_fall_rate_the_analysis_predicts_is_the_upright_one_link_arm_s_in_simulate() {
    let q0 = std::f64::consts::FRAC_PI_2;
    for mode in [ControlMode::Pd, ControlMode::PdDob] {
        let mut cfg = one_link(q0, mode);
        let (model, _) = load_arm(&cfg).unwrap();
        let loops = arm_joint_loops(&cfg, &model);
        assert_eq!(loops.len(), 1);
        assert!((loops[0].gravity_stiffness_nm_per_rad + 1.25 * G).abs() < 1e-7);
        // One joint has no neighbour: its articulated inertia is M11, one loop to check.
        assert_eq!(loops[0].articulated_inertia_kgm2, loops[0].link_inertia_kgm2());
        assert_eq!(loops[0].loops().count(), 1);
        let a = analyze_loop(&loops[0].as_loop(), mode).unwrap();
        assert!(a.stable, "{mode}: the torque loop itself is stable");
        let t = cfg.timing.period_s;
        let mut slow: Vec<f64> = a.poles.iter().filter(|p| p.im == 0.0 && p.re > 0.99).map(|p| p.re.ln() / t).collect();
        slow.sort_by(f64::total_cmp);
        assert_eq!(slow.len(), 2, "{mode}: the link pair is real: {:?}", a.poles);
        let (l2, l1) = (slow[0], slow[1]);
        assert!(l1 > 0.2 && l2 < 0.0, "{mode}: one pole falls away, one settles ({l1}, {l2} 1/s)");
        let shape = |tau: f64| (l1 * tau).exp() - (l2 * tau).exp();
        let (tau1, tau2, t_step) = (2.0, 4.0, 0.5);
        cfg.scenario.arm_step_joint = Some(1);
        cfg.scenario.step_nm = 1e-3;
        cfg.scenario.arm_step_time_s = t_step;
        cfg.scenario.duration_s = t_step + tau2 + 0.01;
        let run = simulate(&cfg).unwrap();
        assert!(run.safety_stop.is_none(), "{mode}: {:?}", run.safety_stop);
        let tr = &run.trace;
        let at = |t: f64| tr.t_s.iter().position(|&s| s >= t - 1e-9).unwrap();
        let (dq1, dq2) = (tr.dq_rad_s[at(t_step + tau1)], tr.dq_rad_s[at(t_step + tau2)]);
        let (predicted, measured) = (shape(tau2) / shape(tau1), dq2 / dq1);
        let drift = tr.q_rad[at(t_step + tau2)] - q0;
        println!(
            "{mode}: poles {l1:.4}, {l2:.4} 1/s; q' grows x{measured:.3} from {tau1} s to {tau2} s after the step, predicted x{predicted:.3} (q - q0 = {drift:.2e} rad at the end)"
        );
        assert!(drift.abs() < 0.05, "{mode}: still in the linear range");
        assert!((measured / predicted - 1.0).abs() < 0.01, "{mode}: simulated x{measured} vs predicted x{predicted}");
        // The gravity compensation is part of the loop: left out of the analysis (a fixed
        // reference), the link would fall at sqrt(|dg/dq| / M11) ≈ 4 1/s, which the run refutes.
        let uncompensated = JointLoop { reference_stiffness_nm_per_rad: 0.0, ..loops[0].as_loop() };
        let r = analyze_loop(&uncompensated, mode).unwrap().poles.iter().map(|p| p.norm()).fold(0.0, f64::max);
        let wrong = r.ln() / t;
        assert!(wrong > 3.0 * l1, "{mode}: without the compensation the analysis predicts {wrong} 1/s");
    }
}

/// The gain margin of joint 2's PD loop, from the analysis, against the nonlinear two-link
/// simulation with joint 2's Kp and Kd scaled (in PD, u = Kp e - Kd tau' is linear in both: a
/// factor on them is a factor on the plant input): 0.8 x the margin stays bounded, 1.25 x grows.
#[test]
fn joint_2_s_gain_margin_separates_a_bounded_two_link_run_from_a_growing_one() {
    let mut cfg = preset("two-link.toml");
    cfg.controller.mode = ControlMode::Pd;
    // Hanging down, where g(q) = 0: PD holds the pose without a static error.
    cfg.scenario.initial_link_angles_rad = vec![-std::f64::consts::FRAC_PI_2, 0.0];
    // The margin is the linear loop's: no URDF effort bound (0.2 Nm on joint 2's motor) to
    // saturate the growing oscillation into a small limit cycle.
    cfg.arm.as_mut().unwrap().enforce_urdf_limits = false;
    let (model, _) = load_arm(&cfg).unwrap();
    let a = analyze_loop(&arm_joint_loops(&cfg, &model)[1].as_loop(), ControlMode::Pd).unwrap();
    let margin = 10f64.powf(a.gain_margin_db.expect("a gain margin") / 20.0);
    println!("joint 2, pd: gain margin {:.2} dB = x{margin:.3}", a.gain_margin_db.unwrap());
    cfg.scenario.arm_step_joint = Some(2);
    cfg.scenario.step_nm = 0.1;
    cfg.scenario.arm_step_time_s = 0.1;
    cfg.scenario.duration_s = 0.6;
    // Bounded: e settles (its sample-to-sample change dies out); beyond the margin it oscillates
    // at the loop's crossover until `plant.motor_torque_limit_nm` holds it in a limit cycle.
    let ripple = |factor: f64| {
        let mut c = cfg.clone();
        let j = &mut c.arm.as_mut().unwrap().joints[1];
        j.kp = Some(cfg.controller.kp * factor * margin);
        j.kd_s = Some(cfg.controller.kd_s * factor * margin);
        let run = simulate(&c).unwrap();
        let tr = &run.trace;
        let e: Vec<f64> = tr.joint(&tr.tau_d_nm, 1).zip(tr.joint(&tr.tau_nm, 1)).map(|(d, t)| d - t).collect();
        let end = tr.t_s[tr.len() - 1];
        let r = (1..e.len()).filter(|&k| tr.t_s[k] >= end - 0.1).map(|k| (e[k] - e[k - 1]).abs()).fold(0.0, f64::max);
        println!(
            "x{factor} of the margin: max |e_k - e_k-1| over the last 0.1 s {r:.3e} Nm, stop {:?}",
            run.safety_stop
        );
        (r, run.safety_stop.is_some())
    };
    let (bounded, stopped) = ripple(0.8);
    assert!(!stopped && bounded < 1e-4, "0.8 x the margin: settled ({bounded} Nm per sample)");
    let (growing, stopped) = ripple(1.25);
    assert!(stopped || growing > 1e-2, "1.25 x the margin: oscillating ({growing} Nm per sample)");
}

/// The two-link arm under `mode` on a joint move from `start` to `target` (`(move start, move
/// duration, run)` [s]), the URDF's limits off.
fn two_link_joint_move(mode: ControlMode, start: [f64; 2], target: [f64; 2], (t0, t, run): (f64, f64, f64)) -> Config {
    let mut cfg = preset("two-link.toml");
    cfg.controller.mode = mode;
    cfg.scenario.arm_scenario = flexjoint_common::config::ArmScenario::JointMove;
    cfg.scenario.initial_link_angles_rad = start.to_vec();
    cfg.scenario.target_link_angles_rad = target.to_vec();
    (cfg.scenario.move_start_s, cfg.scenario.move_duration_s, cfg.scenario.duration_s) = (t0, t, run);
    cfg.arm.as_mut().unwrap().enforce_urdf_limits = false;
    cfg
}

/// `cfg` with joint 1's impedance stiffness at 100 Nm/rad and joint 2's at `k2`.
fn with_stiffness(cfg: &Config, k2: f64) -> Config {
    let mut c = cfg.clone();
    let joints = &mut c.arm.as_mut().unwrap().joints;
    joints[0].impedance_stiffness_nm_per_rad = Some(100.0);
    joints[1].impedance_stiffness_nm_per_rad = Some(k2);
    c
}

/// The impedance is under the stability rule (issue #28): joint 2's joint-impedance stiffness
/// bound from the analysis — the worse of its link inertias, here the articulated one (joint 1
/// soft at 100 Nm/rad gives way) — against the nonlinear two-link simulation of a 0.02 rad joint
/// move: 0.8 x the bound stays bounded, 2 x it grows. The bound with M_22 alone (joint 1 held) lies
/// above what the simulation survives: the reason the rule takes both.
#[test]
fn the_impedance_stiffness_bound_is_conservative_and_close_against_the_two_link_simulation() {
    use flexjoint_sim::analysis::{LinkInertia, analyze_joint};
    let mode = ControlMode::PdDobFf;
    let cfg = two_link_joint_move(mode, [0.0, 0.0], [0.0, 0.02], (0.1, 0.3, 1.0));
    let (model, _) = load_arm(&cfg).unwrap();
    let with_k = |k2: f64| with_stiffness(&cfg, k2);
    // The largest K_22 the analysis calls stable, by bisection on the torque loop's radius.
    let bound = |inertia: Option<LinkInertia>| {
        let stable = |k2: f64| {
            let c = with_k(k2);
            let l = &arm_joint_loops(&c, &model)[1];
            match inertia {
                None => analyze_joint(l, mode).unwrap().1.stable,
                Some(m) => analyze_loop(&l.as_loop_with(m), mode).unwrap().stable,
            }
        };
        let (mut lo, mut hi) = (100.0, 1e6);
        assert!(stable(lo) && !stable(hi));
        for _ in 0..40 {
            let mid = (lo * hi).sqrt();
            if stable(mid) { lo = mid } else { hi = mid }
        }
        lo
    };
    let k_rule = bound(None);
    let k_held = bound(Some(LinkInertia::Held));
    let k_free = bound(Some(LinkInertia::Articulated));
    println!(
        "joint 2's stiffness bound, {mode}: rule {k_rule:.0}, held (M_22) {k_held:.0}, articulated {k_free:.0} Nm/rad"
    );
    assert_eq!(k_rule, k_held.min(k_free), "the rule takes the worse of the two");
    let ends = |k2: f64| {
        let run = simulate(&with_k(k2)).unwrap();
        let tr = &run.trace;
        let end = tr.t_s[tr.len() - 1];
        let e: Vec<f64> = tr.joint(&tr.tau_d_nm, 1).zip(tr.joint(&tr.tau_nm, 1)).map(|(d, t)| d - t).collect();
        let r = (1..e.len()).filter(|&k| tr.t_s[k] >= end - 0.1).map(|k| (e[k] - e[k - 1]).abs()).fold(0.0, f64::max);
        let q2 = tr.joint(&tr.q_rad, 1).last().unwrap();
        println!(
            "K_22 = {k2:.0}: max |e_k - e_k-1| over the last 0.1 s {r:.3e} Nm, q2 {q2:.5} rad, stop {:?}",
            run.safety_stop
        );
        (run.safety_stop.is_none() && r < 1e-3 && (q2 - 0.02).abs() < 2e-3, run.safety_stop.is_some() || r > 1e-2)
    };
    let (settled, _) = ends(0.8 * k_rule);
    assert!(settled, "0.8 x the rule's bound: the move ends settled at its target");
    let (_, growing) = ends(2.0 * k_rule);
    assert!(growing, "2 x the rule's bound: unstable");
    assert!(k_held > 2.0 * k_rule, "M_22 alone would allow what the simulation does not survive");
    // The rule refuses the config that would go unstable, naming the joint and its inertia.
    match flexjoint_sim::analysis::check_config_stability(&with_k(2.0 * k_rule)) {
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.contains("joint2") && msg.contains("articulated inertia"), "{msg}");
        }
        Ok(()) => panic!("a joint impedance of 2 x the bound passed the stability rule"),
    }
}

/// The rule checks a move along its path (issue #28): the preset's Cartesian move at its start and
/// at the law's equilibria with the references at 25-100 % of the path (`rule_poses`). Against the
/// nonlinear simulation, a different code path: the rule's end pose is where `simulate` brings the
/// arm (the flexible joints, their torque loops and the law), and along the simulated path (a pose
/// every 0.5 s of the 10 s) every joint's delay margin stays within 3 µs of the smallest the rule
/// found over its poses — so its five poses stand for the path.
#[test]
fn the_rule_checks_the_presets_move_where_simulate_takes_it() {
    let cfg = preset("panda.toml");
    let (model, _) = load_arm(&cfg).unwrap();
    let mode = cfg.controller.mode;
    let margins_s = |pose: &RulePose| -> Vec<f64> {
        arm_joint_loops_at(&cfg, &model, pose)
            .iter()
            .map(|l| joint_delay_margin_s(l, mode).unwrap().1.expect("stable with a margin"))
            .collect()
    };
    let poses = rule_poses(&cfg, &model).unwrap();
    let whats: Vec<&str> = poses.iter().map(|p| p.what.as_str()).collect();
    assert_eq!(whats, ["the start", "the move at 25 %", "the move at 50 %", "the move at 75 %", "the move's end"]);
    assert_eq!(poses[0].q_rad, cfg.nominal_pose_rad());
    let n = model.dof();
    let mut rule_min = vec![f64::INFINITY; n];
    for p in &poses {
        for (i, m) in margins_s(p).into_iter().enumerate() {
            rule_min[i] = rule_min[i].min(m);
        }
    }
    let run = simulate(&cfg).unwrap();
    assert!(run.safety_stop.is_none());
    let last = &run.trace.q_rad[(run.trace.len() - 1) * n..];
    for (i, (sim, rule)) in last.iter().zip(&poses[4].q_rad).enumerate() {
        assert!((sim - rule).abs() < 1e-4, "joint {}: simulate ends at {sim} rad, the rule's end pose {rule}", i + 1);
    }
    let (mut lo, mut moved) = (vec![f64::INFINITY; n], 0.0f64);
    for k in (0..run.trace.len()).step_by(500) {
        let q = run.trace.q_rad[k * n..(k + 1) * n].to_vec();
        moved = moved.max(q.iter().zip(cfg.nominal_pose_rad()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max));
        let s = minimum_jerk(run.trace.t_s[k], cfg.scenario.move_start_s, cfg.scenario.move_duration_s).0;
        let at =
            RulePose { what: format!("t = {} s", run.trace.t_s[k]), q_rad: q, move_fraction: s, contact_force_n: None };
        for (i, m) in margins_s(&at).into_iter().enumerate() {
            lo[i] = lo[i].min(m);
        }
    }
    assert!(moved > 0.1, "the move moves the joints: {moved} rad");
    for i in 0..n {
        println!(
            "joint {}: {:.1} us over the rule's poses, {:.1} us along the path",
            i + 1,
            rule_min[i] * 1e6,
            lo[i] * 1e6
        );
        assert!(lo[i] >= cfg.controller.min_delay_margin_s, "joint {}: {} s below the rule's floor", i + 1, lo[i]);
        assert!(lo[i] > rule_min[i] - 3e-6, "joint {}: {} s on the path, {} s the rule's", i + 1, lo[i], rule_min[i]);
    }
}

/// A push's last pose is the law's equilibrium against the plane (issue #28): the tests/arm_launch.rs
/// push (K_x = 500 N/m, the reference 2 cm beyond a 5000 N/m plane) ends in contact with the force
/// of the two springs in series, K_x k / (K_x + k) · 2 cm = 9.0909 N, straight up — the analytic
/// figure, to 1e-5 — and `simulate` (pd+dob+ff) settles there: the same force within 1 %, the same pose
/// within 1e-4 rad.
#[test]
fn the_rules_push_pose_is_the_contact_equilibrium_simulate_settles_in() {
    let mut cfg = preset("panda.toml");
    let (model, _) = load_arm(&cfg).unwrap();
    let tip0 = model.tip_pose(&mut model.workspace(), &cfg.nominal_pose_rad()).pos;
    let (k_x, k) = (500.0, 5000.0);
    cfg.scenario.tip_move_m = vec![0.0, 0.0, -0.07];
    cfg.scenario.duration_s = 4.0;
    cfg.arm.as_mut().unwrap().cartesian.stiffness_n_per_m = k_x;
    cfg.plant.contact = Some(ContactParams {
        point_m: [tip0.x, tip0.y, tip0.z - 0.05],
        normal: [0.0, 0.0, 1.0],
        stiffness_n_per_m: k,
        damping_ns_per_m: 50.0,
    });
    let poses = rule_poses(&cfg, &model).unwrap();
    let end = poses.last().unwrap();
    assert_eq!(end.what, "the move's end, in contact");
    assert!(
        poses[1].contact_force_n.is_none() && poses[2].contact_force_n.is_none(),
        "25 and 50 % are above the plane"
    );
    let f = end.contact_force_n.unwrap();
    let expected = k_x * k / (k_x + k) * 0.02;
    // (1e-5: the null space's regularisation of J Jᵀ, 1e-6, leaks a few tens of µN into the tip.)
    assert!((f[2] - expected).abs() < 1e-5 * expected && f[0] == 0.0 && f[1] == 0.0, "{f:?} against {expected} N up");
    check_config_stability(&cfg).unwrap();
    let run = simulate(&cfg).unwrap();
    assert!(run.safety_stop.is_none());
    let (tr, n) = (&run.trace, model.dof());
    let f_sim = tr.f_contact_n[tr.len() - 1];
    assert!((f_sim - expected).abs() < 0.01 * expected, "simulate's force {f_sim} N against {expected} N");
    for (i, (sim, rule)) in tr.q_rad[(tr.len() - 1) * n..].iter().zip(&end.q_rad).enumerate() {
        assert!((sim - rule).abs() < 1e-4, "joint {}: simulate ends at {sim} rad, the rule's pose {rule}", i + 1);
    }
}

/// Why the rule checks the path (issue #28): the two-link arm's elbow moves from 2.8 rad to 0, where
/// its articulated inertia is smallest (the shoulder, free, gives way most), with joint 2's
/// impedance stiffness between the stability bounds at the two ends. Every loop passes at the
/// start; the rule refuses the config, naming joint 2 on the move; the nonlinear simulation of the
/// move is settled before it and goes unstable on the way (a safety stop by its end).
#[test]
fn the_rule_refuses_a_move_into_a_pose_its_loop_does_not_survive() {
    let mode = ControlMode::PdDobFf;
    let cfg = two_link_joint_move(mode, [0.0, 2.8], [0.0, 0.0], (0.5, 1.0, 3.0));
    let (model, _) = load_arm(&cfg).unwrap();
    let with_k = |k2: f64| with_stiffness(&cfg, k2);
    // Joint 2's largest stable stiffness at elbow angle q2 (the worse inertia), by bisection.
    let bound = |q2: f64| {
        let at = RulePose { what: "probe".into(), q_rad: vec![0.0, q2], move_fraction: 0.0, contact_force_n: None };
        let stable = |k2: f64| joint_delay_margin_s(&arm_joint_loops_at(&with_k(k2), &model, &at)[1], mode).unwrap().0;
        let (mut lo, mut hi) = (100.0, 1e6);
        assert!(stable(lo) && !stable(hi));
        for _ in 0..40 {
            let mid = (lo * hi).sqrt();
            if stable(mid) { lo = mid } else { hi = mid }
        }
        lo
    };
    let (at_start, at_end) = (bound(2.8), bound(0.0));
    println!("joint 2's stiffness bound: {at_start:.0} Nm/rad at q2 = 2.8, {at_end:.0} at q2 = 0");
    assert!(at_start > 1.5 * at_end, "the bound falls along the move");
    let k2 = (at_start * at_end).sqrt();
    let c = with_k(k2);
    let start = arm_joint_loops(&c, &model);
    check_loops(&start, mode, c.controller.min_delay_margin_s, "test").expect("the start's loops pass");
    match check_config_stability(&c) {
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.contains("joint2 at the move"), "{msg}");
            println!("refused: {msg}");
        }
        Ok(()) => panic!("a move into an unstable pose passed the rule"),
    }
    let run = simulate(&c).unwrap();
    let tr = &run.trace;
    let e: Vec<f64> = tr.joint(&tr.tau_d_nm, 1).zip(tr.joint(&tr.tau_nm, 1)).map(|(d, t)| d - t).collect();
    let ripple = |from_s: f64, to_s: f64| {
        (1..e.len())
            .filter(|&k| (from_s..to_s).contains(&tr.t_s[k]))
            .map(|k| (e[k] - e[k - 1]).abs())
            .fold(0.0, f64::max)
    };
    let before = ripple(0.4, 0.5);
    let end = tr.t_s[tr.len() - 1];
    let after = ripple(end - 0.1, end + 1.0);
    println!(
        "K_22 = {k2:.0}: max |e_k - e_k-1| {before:.2e} Nm before the move, {after:.2e} at the end ({end} s), stop {:?}",
        run.safety_stop
    );
    assert!(before < 1e-3, "settled at the start: {before} Nm per sample");
    assert!(run.safety_stop.is_some() || after > 1e-2, "unstable after the move: {after} Nm per sample");
}
