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
