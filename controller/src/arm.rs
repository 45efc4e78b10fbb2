//! An arm's outer loop (issue #18): gravity compensation from the controller's own model of the
//! URDF, which sets each joint's desired torque for the paper's PD (+ DOB) of Fig. 4 on every
//! joint ([`crate::cycle::ControlCycle`] runs both).
//!
//! ```text
//! tau_d,i = g_i(q̂) [+ step_nm on joint j for t >= arm_step_time_s]            gravity-comp
//! tau_m,i = TorqueController_i(tau_d,i, tau_i, theta_i', q_i')                 PD (11) + DOB (Fig. 4)
//! ```
//!
//! Each joint runs its own [`TorqueController`](crate::TorqueController) — the 1-DOF code unchanged, with its own nominal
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
//! g(q̂_k), computed by [`GravityCompensation::prepare_next`] at the end of cycle k−1, once command k−1
//! has gone out, at the prediction q̂_k = q_{k−1} + T q'_{k−1}. The sample-to-command path holds
//! only the joint controllers. The prediction's error is T²|q''|/2: 5e-5 rad at 100 rad/s², a few
//! mNm of gravity. That is far below what the zero-order hold already costs the exact law, whose
//! command acts ~0.25–1.25 ms after its sample (docs/ARM.md §7 measures the difference).
//! [`GravityCompensation::desired`] falls back to the exact g(q_k) whenever no prediction was made for
//! this sample's time: the first sample, after a restart, after skipped samples.
//! `arm.predict_gravity = false` keeps the exact law (for comparison, or a driver whose samples
//! are not evenly spaced).
//!
//! The gravity model is the controller's own [`ArmModel`] (loaded from the same URDF as the plant,
//! but a separate instance with its own workspace). [`GravityCompensation::desired`] and
//! [`GravityCompensation::prepare_next`] allocate nothing (N = 7 tested, `tests/arm_alloc.rs`).

use crate::cycle::JointsInput;
use crate::impedance::Impedance;
use flexjoint_arm::{ArmModel, ArmWorkspace};
use flexjoint_common::config::Config;
use flexjoint_common::metrics::WINDOW_TOLERANCE_S;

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

/// The nominal link inertia Jn,i of every joint of `cfg`'s arm [kg m^2]: the configured
/// `arm.joint[i].nominal_link_inertia_kgm2`, else M(q_nom)_ii of `model` at the nominal pose
/// (module doc). The DOBs' nominal plants use it, and the plant's truth defines each joint's
/// input-equivalent disturbance against it.
pub fn nominal_link_inertias_kgm2(cfg: &Config, model: &ArmModel) -> Vec<f64> {
    let Some(arm) = cfg.arm.as_ref() else { return Vec::new() };
    let mut ws = model.workspace();
    let m_nom = model.mass_matrix(&mut ws, &cfg.nominal_pose_rad()).clone();
    arm.joints.iter().enumerate().map(|(i, j)| j.nominal_link_inertia_kgm2.unwrap_or(m_nom[(i, i)])).collect()
}

/// Gravity compensation (+ the torque step of `scenario.arm_step_joint`, + the impedance of the
/// scenario, [`crate::impedance`]): every joint's desired torque from the controller's own
/// rigid-body model. Build once (allocates), then
/// [`Self::desired`] once per period (allocation-free).
#[derive(Debug, Clone)]
pub struct GravityCompensation {
    model: ArmModel,
    ws: ArmWorkspace,
    g_nm: Vec<f64>,
    tau_d_nm: Vec<f64>,
    step: Option<ArmStep>,
    period_s: f64,
    predict: bool,
    /// The last step's predicted angles of the next sample, q + T q', and that sample's time
    /// (None: nothing to predict from).
    q_pred_rad: Vec<f64>,
    pred_t_s: Option<f64>,
    /// Gravity at `q_pred_rad`, for the sample at `next_t_s` ([`Self::prepare_next`]).
    g_next_nm: Vec<f64>,
    next_t_s: Option<f64>,
    /// The impedance on top of gravity (scenarios `hold`, `joint-move`, `cartesian-*`).
    impedance: Option<Box<Impedance>>,
}

impl GravityCompensation {
    /// The outer loop of `cfg`'s `[arm]` on `model`, the controller's own rigid-body model of the
    /// URDF (gravity set).
    pub fn new(cfg: &Config, model: ArmModel) -> Self {
        let n = model.dof();
        let s = &cfg.scenario;
        let step = s.arm_step_joint.map(|j| ArmStep { joint: j - 1, step_nm: s.step_nm, time_s: s.arm_step_time_s });
        Self {
            ws: model.workspace(),
            impedance: Impedance::new(cfg, &model).map(Box::new),
            model,
            g_nm: vec![0.0; n],
            tau_d_nm: vec![0.0; n],
            step,
            period_s: cfg.timing.period_s,
            predict: cfg.arm.as_ref().is_none_or(|a| a.predict_gravity),
            q_pred_rad: vec![0.0; n],
            pred_t_s: None,
            g_next_nm: vec![0.0; n],
            next_t_s: None,
        }
    }

    /// After the command of the last [`Self::desired`] has gone out: gravity at the angles it
    /// predicted for the next sample, q̂ = q + T q' (T = `timing.period_s`), for the next call to
    /// use if its sample comes at the predicted time. Nothing if no prediction was made (a
    /// rejected sample, or `arm.predict_gravity = false`). Allocation-free.
    pub fn prepare_next(&mut self) {
        self.next_t_s = None;
        if let Some(t) = self.pred_t_s.take() {
            self.model.gravity_torques(&mut self.ws, &self.q_pred_rad, &mut self.g_next_nm);
            if let Some(imp) = self.impedance.as_mut() {
                imp.prepare_next(&self.model, &mut self.ws, &self.q_pred_rad);
            }
            self.next_t_s = Some(t);
        }
    }

    /// Forget the prediction (a restart, a rejected sample): the next sample gets the exact g(q).
    pub fn forget_prediction(&mut self) {
        self.pred_t_s = None;
        self.next_t_s = None;
    }

    /// The step on top of gravity compensation, if any.
    pub fn arm_step(&self) -> Option<ArmStep> {
        self.step
    }

    /// A new height of the step (`scenario.step_nm`, tuned live), from the next sample on.
    pub fn set_step_nm(&mut self, step_nm: f64) {
        if let Some(s) = &mut self.step {
            s.step_nm = step_nm;
        }
    }

    /// The impedance outer loop on top of gravity, if the scenario has one.
    pub fn impedance(&self) -> Option<&Impedance> {
        self.impedance.as_deref()
    }

    /// The gravity torques the last call used, g(q̂) or g(q) (module doc) [Nm].
    pub fn gravity_nm(&self) -> &[f64] {
        &self.g_nm
    }

    /// Every joint's desired torque for sample `x`: gravity (predicted by [`Self::prepare_next`]
    /// for this sample, else at its measured link angles) plus the step; and the prediction for
    /// the next sample. `x`'s link angles must be finite. Allocation-free.
    pub fn desired(&mut self, x: &JointsInput<'_>) -> &[f64] {
        self.pred_t_s = None;
        // The prediction made for this sample's time, else g(q) of the sample (module doc).
        let predicted = match self.next_t_s.take() {
            // Half a period: a real driver's sample times jitter; a skipped sample is a whole one.
            Some(t) if (x.t_s - t).abs() < 0.5 * self.period_s => {
                std::mem::swap(&mut self.g_nm, &mut self.g_next_nm);
                true
            }
            _ => {
                self.model.gravity_torques(&mut self.ws, x.link_angle_rad, &mut self.g_nm);
                false
            }
        };
        // What the next sample's gravity will be taken at (computed after the command is out).
        if self.predict {
            for ((p, &q), &qd) in self.q_pred_rad.iter_mut().zip(x.link_angle_rad).zip(x.link_velocity_rad_s) {
                *p = q + self.period_s * qd;
            }
            let t = x.t_s + self.period_s;
            self.pred_t_s = (t.is_finite() && self.q_pred_rad.iter().all(|p| p.is_finite())).then_some(t);
        }
        self.tau_d_nm.copy_from_slice(&self.g_nm);
        if let Some(s) = self.step
            // Plant time is a sum of RK4 steps: the sample at the step time may be 1e-12 early.
            && x.t_s >= s.time_s - WINDOW_TOLERANCE_S
        {
            self.tau_d_nm[s.joint] += s.step_nm;
        }
        if let Some(imp) = self.impedance.as_mut() {
            imp.add_torques(&self.model, &mut self.ws, x, predicted, &mut self.tau_d_nm);
        }
        &self.tau_d_nm
    }
}
