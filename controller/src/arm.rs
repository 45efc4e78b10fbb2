//! The arm's controller (issue #18): the paper's PD (+ DOB) of Fig. 4 on every joint, and an
//! outer loop that sets each joint's desired torque as arms are used.
//!
//! ```text
//! tau_d,i = g_i(q̂) [+ step_nm on joint j for t >= arm_step_time_s]            gravity-comp
//! tau_m,i = TorqueController_i(tau_d,i, tau_i, theta_i', q_i')                 PD (11) + DOB (Fig. 4)
//! ```
//!
//! Each joint runs its own [`TorqueController`] — the 1-DOF code unchanged, with its own nominal
//! plant (eq. 8) and Q31 (eq. 10) — so whatever the other links do to joint i (inertial coupling
//! through M(q), Coriolis/centrifugal torques, gravity error) is, for joint i's DOB, part of its
//! lumped disturbance: what a per-joint DOB is for.
//!
//! **Nominal link inertia.** Joint i's nominal plant needs one link inertia Jn,i. Unless the config
//! gives `arm.joint[i].nominal_link_inertia_kgm2`, it is `M(q_nom)_ii`, the diagonal entry of the
//! controller's own mass matrix at the nominal pose `q_nom = scenario.initial_link_angles_rad`:
//! the inertia joint i moves when every other joint is locked, at the pose the arm works around.
//! Its change with the pose (and the off-diagonal terms) is left to the DOB.
//!
//! **Desired torque rate.** tau_d' = 0 and tau_d'' = 0: the rate of g(q(t)) (∂g/∂q q') is not fed
//! forward (the arm moves slowly in gravity-comp; the step has no derivative kick, as the 1-DOF
//! step).
//!
//! **Start.** At the first plausible sample every joint's DOB is set to its steady state for the
//! measured tau_i and the holding command tau_i/n_i (the arm held in its pose by its motors), so
//! d_hat starts at its static value instead of a transient from zero.
//!
//! **Gravity off the critical path.** g(q) by RNEA is the cycle's largest piece of work: about
//! 0.9 µs at the median in the real-time loop (cold caches), more than the seven joint controllers
//! together (BENCHMARKS.md "The arm"). The command of sample k therefore uses
//! g(q̂_k), computed by [`ArmController::prepare_next`] at the end of cycle k−1, once command k−1
//! has gone out, at the prediction q̂_k = q_{k−1} + T q'_{k−1}. The sample-to-command path holds
//! only the joint controllers. The prediction's error is T²|q''|/2: 5e-5 rad at 100 rad/s², a few
//! mNm of gravity. That is far below what the zero-order hold already costs the exact law, whose
//! command acts ~0.25–1.25 ms after its sample (docs/ARM.md §7 measures the difference).
//! [`ArmController::step`] falls back to the exact g(q_k) whenever no prediction was made for
//! this sample's time: the first sample, after a restart, after skipped samples.
//! `arm.predict_gravity = false` keeps the exact law (for comparison, or a driver whose samples
//! are not evenly spaced).
//!
//! The gravity model is the controller's own [`ArmModel`] (loaded from the same URDF as the plant,
//! but a separate instance with its own workspace). [`ArmController::step`] and
//! [`ArmController::prepare_next`] allocate nothing (N = 7 tested, `tests/arm_alloc.rs`).

use crate::torque::{ControlInput, ControlOutput, Desired, TorqueController};
use flexjoint_arm::{ArmModel, ArmWorkspace};
use flexjoint_common::config::{ArmParams, Config, ControlMode};
use flexjoint_common::metrics::WINDOW_TOLERANCE_S;
use flexjoint_common::samples::command_flags;

/// What the controller reads from the arm's sensors at one sample: N entries per slice, joint order
/// of the URDF chain (= `[[arm.joint]]` order).
#[derive(Debug, Clone, Copy)]
pub struct ArmInput<'a> {
    /// Scenario time of the sample [s].
    pub t_s: f64,
    /// Measured joint torques [Nm].
    pub tau_nm: &'a [f64],
    /// Link angles q [rad] (for the gravity model).
    pub link_angle_rad: &'a [f64],
    /// Link velocities q' [rad/s].
    pub link_velocity_rad_s: &'a [f64],
    /// Motor velocities theta' (motor side) [rad/s].
    pub motor_velocity_rad_s: &'a [f64],
}

/// The torque step on top of gravity compensation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmStep {
    /// 0-based joint index.
    pub joint: usize,
    /// Height [Nm].
    pub step_nm: f64,
    /// Start [s].
    pub time_s: f64,
}

/// The motor torque bound of every joint [Nm]: `limit_nm` (the config's `plant.` or
/// `controller.motor_torque_limit_nm`), lowered to the URDF's `effort` reflected to the motor
/// side, effort_i / n_i, where the URDF gives an effort and `arm.enforce_urdf_limits` holds. The
/// joint torque then settles at most at the effort (n τm at rest); the spring may carry more for
/// a moment.
pub fn motor_torque_limits_nm(cfg: &Config, limit_nm: f64, model: &ArmModel) -> Vec<f64> {
    let Some(arm) = cfg.arm.as_ref() else {
        return vec![limit_nm; model.dof()];
    };
    model
        .joints()
        .iter()
        .zip(&arm.joints)
        .map(|(j, p)| {
            let effort = j.limits.effort_nm;
            if arm.enforce_urdf_limits && effort > 0.0 { limit_nm.min(effort / p.gear_ratio) } else { limit_nm }
        })
        .collect()
}

/// PD (+ DOB) on every joint with gravity compensation. Build once (allocates), then call
/// [`ArmController::step`] once per period (allocation-free).
#[derive(Debug, Clone)]
pub struct ArmController {
    model: ArmModel,
    ws: ArmWorkspace,
    joints: Vec<TorqueController>,
    gear_ratio: Vec<f64>,
    nominal_inertia_kgm2: Vec<f64>,
    g_nm: Vec<f64>,
    out: Vec<ControlOutput>,
    step: Option<ArmStep>,
    started: bool,
    period_s: f64,
    predict: bool,
    /// The last step's predicted angles of the next sample, q + T q', and that sample's time
    /// (None: nothing to predict from, the step did not run the law).
    q_pred_rad: Vec<f64>,
    pred_t_s: Option<f64>,
    /// Gravity at `q_pred_rad`, for the sample at `next_t_s` ([`ArmController::prepare_next`]).
    g_next_nm: Vec<f64>,
    next_t_s: Option<f64>,
}

impl ArmController {
    /// The controller of `cfg`'s `[arm]` with `model`, the controller's own rigid-body model of
    /// the URDF (gravity set). Computes the nominal link inertias at the nominal pose and
    /// discretises every joint's DOB.
    ///
    /// Panics if `cfg` has no `[arm]` or `model` has another number of joints than
    /// `[[arm.joint]]` tables (the setup, `flexjoint_sim::arm`, checks both first with errors
    /// naming the key).
    pub fn new(cfg: &Config, model: ArmModel) -> Self {
        let arm: &ArmParams = cfg.arm.as_ref().expect("ArmController needs a config with [arm]");
        let n = arm.joints.len();
        assert_eq!(model.dof(), n, "the model has {} joints, the config {n} [[arm.joint]] tables", model.dof());
        let mut ws = model.workspace();
        let q_nom = cfg.arm_nominal_pose_rad();
        let m_nom = model.mass_matrix(&mut ws, &q_nom).clone();
        let limits_nm = motor_torque_limits_nm(cfg, cfg.controller.motor_torque_limit_nm, &model);
        let mut joints = Vec::with_capacity(n);
        let mut nominal_inertia_kgm2 = Vec::with_capacity(n);
        for (i, j) in arm.joints.iter().enumerate() {
            let jn = j.nominal_link_inertia_kgm2.unwrap_or(m_nom[(i, i)]);
            let mut c = cfg.arm_joint_config(i, jn, jn);
            // The plant's bound on this motor (the URDF's effort / n): the DOB must know what the
            // motor can give, or it integrates a torque that never arrives.
            c.controller.motor_torque_limit_nm = limits_nm[i];
            joints.push(TorqueController::new(&c));
            nominal_inertia_kgm2.push(jn);
        }
        let s = &cfg.scenario;
        let step = s.arm_step_joint.map(|j| ArmStep { joint: j - 1, step_nm: s.step_nm, time_s: s.arm_step_time_s });
        Self {
            gear_ratio: arm.joints.iter().map(|j| j.gear_ratio).collect(),
            model,
            ws,
            joints,
            nominal_inertia_kgm2,
            g_nm: vec![0.0; n],
            out: vec![ControlOutput::default(); n],
            step,
            started: false,
            period_s: cfg.timing.period_s,
            predict: arm.predict_gravity,
            q_pred_rad: vec![0.0; n],
            pred_t_s: None,
            g_next_nm: vec![0.0; n],
            next_t_s: None,
        }
    }

    /// After the command of the last [`Self::step`] has gone out: gravity at the angles that step
    /// predicted for the next sample, q̂ = q + T q' (T = `timing.period_s`), for the next step to
    /// use if its sample comes at the predicted time. Nothing if that step did not run the law (a
    /// rejected sample), or with `arm.predict_gravity = false`. Allocation-free.
    pub fn prepare_next(&mut self) {
        self.next_t_s = None;
        if let Some(t) = self.pred_t_s.take() {
            self.model.gravity_torques(&mut self.ws, &self.q_pred_rad, &mut self.g_next_nm);
            self.next_t_s = Some(t);
        }
    }

    /// Number of joints N.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// The control mode (the same on every joint).
    pub fn mode(&self) -> ControlMode {
        self.joints[0].mode()
    }

    /// Joint i's controller (its nominal plant, last output).
    pub fn joint(&self, i: usize) -> &TorqueController {
        &self.joints[i]
    }

    /// The nominal link inertias Jn,i in use [kg m^2].
    pub fn nominal_link_inertias_kgm2(&self) -> &[f64] {
        &self.nominal_inertia_kgm2
    }

    /// The step on top of gravity compensation, if any.
    pub fn arm_step(&self) -> Option<ArmStep> {
        self.step
    }

    /// The gravity torques the last cycle used, g(q̂) or g(q) (module doc) [Nm].
    pub fn gravity_nm(&self) -> &[f64] {
        &self.g_nm
    }

    /// The last outputs, one per joint.
    pub fn outputs(&self) -> &[ControlOutput] {
        &self.out
    }

    /// Start over bumplessly at the next sample.
    pub fn restart(&mut self) {
        self.started = false;
        self.pred_t_s = None;
        self.next_t_s = None;
    }

    /// One control cycle: gravity (predicted by [`Self::prepare_next`] for this sample, else at
    /// its measured link angles), the desired torques, then every joint's PD (+ DOB). Returns one
    /// output per joint (`tau_m` is the command). A sample with a non-finite link angle is not
    /// used: every joint repeats its last output, flagged `INPUT_REJECTED` (a non-finite torque or
    /// velocity is handled per joint by [`TorqueController::step_to`]). Allocation-free.
    pub fn step(&mut self, x: &ArmInput<'_>) -> &[ControlOutput] {
        let n = self.joints.len();
        assert!(
            x.tau_nm.len() == n
                && x.link_angle_rad.len() == n
                && x.link_velocity_rad_s.len() == n
                && x.motor_velocity_rad_s.len() == n,
            "ArmInput slices must have {n} entries"
        );
        self.pred_t_s = None;
        if !x.link_angle_rad.iter().all(|q| q.is_finite()) {
            for (o, c) in self.out.iter_mut().zip(&self.joints) {
                *o = *c.last_output();
                o.flags |= command_flags::INPUT_REJECTED;
            }
            return &self.out;
        }
        if !self.started {
            for ((c, &tau), &ratio) in self.joints.iter_mut().zip(x.tau_nm).zip(&self.gear_ratio) {
                if tau.is_finite() {
                    c.reset_holding(tau, tau / ratio);
                }
            }
            self.started = true;
        }
        // The prediction made for this sample's time, else g(q) of the sample (module doc).
        match self.next_t_s.take() {
            // Half a period: a real driver's sample times jitter; a skipped sample is a whole one.
            Some(t) if (x.t_s - t).abs() < 0.5 * self.period_s => std::mem::swap(&mut self.g_nm, &mut self.g_next_nm),
            _ => self.model.gravity_torques(&mut self.ws, x.link_angle_rad, &mut self.g_nm),
        }
        // What the next sample's gravity will be taken at (computed after the command is out).
        if self.predict {
            for ((p, &q), &qd) in self.q_pred_rad.iter_mut().zip(x.link_angle_rad).zip(x.link_velocity_rad_s) {
                *p = q + self.period_s * qd;
            }
            let t = x.t_s + self.period_s;
            self.pred_t_s = (t.is_finite() && self.q_pred_rad.iter().all(|p| p.is_finite())).then_some(t);
        }
        for i in 0..n {
            let mut tau_d = self.g_nm[i];
            if let Some(s) = self.step
                && s.joint == i
                // Plant time is a sum of RK4 steps: the sample at the step time may be 1e-12 early.
                && x.t_s >= s.time_s - WINDOW_TOLERANCE_S
            {
                tau_d += s.step_nm;
            }
            let input = ControlInput {
                t_s: x.t_s,
                tau_nm: x.tau_nm[i],
                motor_velocity_rad_s: x.motor_velocity_rad_s[i],
                link_velocity_rad_s: x.link_velocity_rad_s[i],
            };
            self.out[i] = self.joints[i].step_to(&input, Desired { tau: tau_d, rate: 0.0, accel: 0.0 });
        }
        &self.out
    }
}
