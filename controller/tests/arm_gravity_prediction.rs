//! The arm controller's gravity off the critical path (`flexjoint_controller::arm`, module doc):
//! sample k uses the gravity `prepare_next` computed after sample k−1 at q̂ = q + T q', the exact
//! g(q_k) whenever no prediction was made for its time, and always with `predict_gravity = false`.

use flexjoint_arm::{ArmModel, Chain};
use flexjoint_common::config::Config;
use flexjoint_controller::{ControlCycle, JointsInput};
use std::path::Path;

struct Sample {
    t: f64,
    q: [f64; 7],
    dq: [f64; 7],
}

impl Sample {
    fn at(t: f64) -> Self {
        let (mut q, mut dq) = ([0.0; 7], [0.0; 7]);
        for i in 0..7 {
            let w = 1.0 + i as f64;
            q[i] = -0.5 + 0.3 * (w * t).sin();
            dq[i] = 0.3 * w * (w * t).cos();
        }
        Self { t, q, dq }
    }
    fn input(&self) -> JointsInput<'_> {
        const TAU: [f64; 7] = [1.0; 7];
        JointsInput {
            t_s: self.t,
            tau_nm: &TAU,
            link_angle_rad: &self.q,
            link_velocity_rad_s: &self.dq,
            motor_velocity_rad_s: &self.dq,
        }
    }
}

fn panda(predict: bool) -> (ControlCycle, ArmModel) {
    let mut cfg = Config::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/panda-step.toml")).unwrap();
    cfg.arm.as_mut().unwrap().predict_gravity = predict;
    let model =
        ArmModel::from_urdf_file(&cfg.arm.as_ref().unwrap().urdf, &Chain::Auto).unwrap().with_gravity_magnitude(9.81);
    (ControlCycle::arm(&cfg, model.clone()), model)
}

fn gravity(model: &ArmModel, q: &[f64]) -> Vec<f64> {
    let mut g = vec![0.0; 7];
    model.gravity_torques(&mut model.workspace(), q, &mut g);
    g
}

#[test]
fn each_sample_uses_the_gravity_predicted_for_it_and_the_exact_one_otherwise() {
    let (mut c, model) = panda(true);
    let t_period = 1e-3;
    let first = Sample::at(0.0);
    c.step(&first.input());
    assert_eq!(c.gravity_nm(), gravity(&model, &first.q), "the first sample: exact");
    c.prepare_next();
    let mut prev = first;
    for k in 1..50 {
        let s = Sample::at(k as f64 * t_period);
        c.step(&s.input());
        let q_hat: Vec<f64> = prev.q.iter().zip(&prev.dq).map(|(q, dq)| q + t_period * dq).collect();
        assert_eq!(c.gravity_nm(), gravity(&model, &q_hat), "sample {k}: g(q + T q') of sample {}", k - 1);
        // The prediction is close to the exact value (q'' = O(10) rad/s^2 here).
        let exact = gravity(&model, &s.q);
        let err = c.gravity_nm().iter().zip(&exact).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(err > 0.0 && err < 1e-3, "sample {k}: |g(q̂) - g(q)| = {err} Nm");
        c.prepare_next();
        prev = s;
    }
    // A skipped sample (the next one comes 2 T later): no prediction for it, the exact gravity.
    let late = Sample::at(prev.t + 2.0 * t_period);
    c.step(&late.input());
    assert_eq!(c.gravity_nm(), gravity(&model, &late.q), "after a skipped sample: exact");
    // After a restart (stale sensor): exact.
    c.prepare_next();
    c.restart();
    let next = Sample::at(late.t + t_period);
    c.step(&next.input());
    assert_eq!(c.gravity_nm(), gravity(&model, &next.q), "after a restart: exact");
    // A rejected sample (a non-finite angle) predicts nothing: the one after it is exact.
    c.prepare_next();
    let mut bad = Sample::at(next.t + t_period);
    bad.q[3] = f64::NAN;
    c.step(&bad.input());
    c.prepare_next();
    let after = Sample::at(bad.t + t_period);
    c.step(&after.input());
    assert_eq!(c.gravity_nm(), gravity(&model, &after.q), "after a rejected sample: exact");
}

#[test]
fn predict_gravity_false_is_the_exact_law() {
    let (mut c, model) = panda(false);
    for k in 0..20 {
        let s = Sample::at(k as f64 * 1e-3);
        c.step(&s.input());
        assert_eq!(c.gravity_nm(), gravity(&model, &s.q), "sample {k}");
        c.prepare_next();
    }
}

/// The Cartesian impedance's kinematics predicted at q̂ and corrected to first order
/// (`flexjoint_controller::impedance`, "Where it runs"): at rest at the start pose, a sample that
/// comes δ away from the prediction gets an impedance torque (τd − g) equal to the exact law's up to
/// O(δ²) — halving δ quarters the difference — while the torque itself is O(δ); without the
/// correction the difference would be the whole torque.
#[test]
fn the_cartesian_law_corrects_its_predicted_kinematics_to_second_order() {
    let preset = || Config::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/panda.toml")).unwrap();
    let cycle = |predict: bool| {
        let mut cfg = preset();
        cfg.arm.as_mut().unwrap().predict_gravity = predict;
        let model = ArmModel::from_urdf_file(&cfg.arm.as_ref().unwrap().urdf, &Chain::Auto)
            .unwrap()
            .with_gravity_magnitude(9.81);
        ControlCycle::arm(&cfg, model)
    };
    let q_s: Vec<f64> = preset().nominal_pose_rad();
    // The impedance torque of the second sample, δ away from the first (at rest: q̂ = q_s).
    let impedance_torque = |predict: bool, delta: f64| -> Vec<f64> {
        let mut c = cycle(predict);
        let (zero, tau) = ([0.0; 7], [1.0; 7]);
        fn input<'a>(t_s: f64, q: &'a [f64], tau: &'a [f64], zero: &'a [f64]) -> JointsInput<'a> {
            JointsInput { t_s, tau_nm: tau, link_angle_rad: q, link_velocity_rad_s: zero, motor_velocity_rad_s: zero }
        }
        c.step(&input(0.0, &q_s, &tau, &zero));
        c.prepare_next();
        let q: Vec<f64> =
            q_s.iter().enumerate().map(|(i, q)| q + delta * [1.0, -0.7, 0.5, 0.9, -1.0, 0.6, -0.8][i]).collect();
        let tau_d: Vec<f64> = c.step(&input(1e-3, &q, &tau, &zero)).iter().map(|o| o.tau_d).collect();
        tau_d.iter().zip(c.gravity_nm()).map(|(t, g)| t - g).collect()
    };
    let max_abs = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let mut last: Option<(f64, f64)> = None;
    for delta in [1e-3, 5e-4, 2.5e-4] {
        let (predicted, exact) = (impedance_torque(true, delta), impedance_torque(false, delta));
        let size = max_abs(&exact);
        let diff = max_abs(&predicted.iter().zip(&exact).map(|(p, e)| p - e).collect::<Vec<_>>());
        println!("delta {delta:e} rad: impedance torque {size:.3e} Nm, predicted - exact {diff:.3e} Nm");
        assert!(size > 1e3 * delta * 0.05, "the law pulls back: {size} Nm");
        assert!(diff > 0.0, "delta {delta}: the predicted kinematics were used");
        assert!(diff < 0.01 * size, "delta {delta}: {diff} Nm of {size} Nm");
        if let Some((d0, diff0)) = last {
            let order = (diff0 / diff).ln() / (d0 / delta).ln();
            assert!((1.7..2.3).contains(&order), "the difference shrinks as delta^{order}, not delta^2");
        }
        last = Some((delta, diff));
    }
}
