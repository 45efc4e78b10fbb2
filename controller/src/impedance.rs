//! The arm's compliant outer loops (issue #28): joint and Cartesian impedance above every joint's
//! torque loop, as the DLR/KUKA LWR and the Franka Panda put them over their joint-torque feedback
//! (Albu-Schäffer, Ott, Hirzinger, IJRR 2007; Ott 2008). Their output is each joint's desired
//! torque τd,i, which the paper's PD (+ DOB) of that joint then tracks
//! ([`crate::cycle::ControlCycle`]); gravity compensation g(q) is added by
//! [`crate::arm::GravityCompensation`], which owns this term.
//!
//! ```text
//! joint:      τd = g(q) + K_q (q_ref − q) + D_q (q'_ref − q')
//! Cartesian:  τd = g(q) + Jᵀ(q) [K (x_ref − x) − D (ẋ − ẋ_ref)] + (1 − Jᵀ (J Jᵀ)⁻¹ J) [K_n (q_s − q) − D_n q']
//! ```
//!
//! - x is the tip: the origin of the tip link's frame and its orientation, in the URDF's root
//!   frame, from the controller's own [`ArmModel`] (forward kinematics and the geometric
//!   Jacobian J, rows linear then angular: [`ArmModel::tip_jacobian`]). The orientation error is
//!   the rotation vector of R_ref Rᵀ (angle times axis, in the root frame).
//! - **References.** The start pose q_s (and its tip pose) is the first plausible sample's: the
//!   arm holds where it is when the controller takes over. Moves follow a minimum-jerk profile
//!   s(τ) = 10τ³ − 15τ⁴ + 6τ⁵, τ = (t − t0)/T, with its velocity fed forward (q'_ref, ẋ_ref), so
//!   the damper does not drag against the move; `joint-move` goes to
//!   `scenario.target_link_angles_rad`, `cartesian-move` shifts the tip's position by
//!   `scenario.tip_move_m` and holds its orientation.
//! - **Damping.** Given per joint, or from a damping ratio: D_q,i = 2 ζ sqrt(K_q,i M_ii) and, per
//!   Cartesian axis, D_i = 2 ζ sqrt(K_i Λ_i) with Λ_i = 1/(J M⁻¹ Jᵀ)_ii, the arm's apparent mass
//!   (inertia) at the tip along that axis — both at the nominal pose, computed once. Libfranka's
//!   example takes 2 sqrt(K), i.e. a unit mass; the apparent mass makes ζ mean what it says.
//! - **Null space** (more than 6 joints): the joint-space spring towards q_s, projected by
//!   1 − Jᵀ (J Jᵀ)⁻¹ J so that it produces no force at the tip, keeps a 7-joint arm's elbow from
//!   drifting. J Jᵀ is regularised by 1e-6 so a singular pose does not blow it up.
//! - **Where it runs.** The Cartesian law's kinematics — the tip pose, J and, for the null space,
//!   (J Jᵀ + ε)⁻¹ — are computed off the sample-to-command path, with gravity
//!   ([`crate::arm`]): after command k−1 has gone out, at the predicted angles q̂ = q + T q'
//!   ([`Impedance::prepare_next`]). The path corrects them to the sample's measured q to first
//!   order: x ≈ x(q̂) + J_v δq, R ≈ exp([J_ω δq]×) R(q̂), δq = q − q̂ (T q'' T/2 ≈ 5e-5 rad at
//!   100 rad/s², so the tip is off by O(δq²): nanometres), and uses J(q̂) itself (off by O(δq)
//!   relative). Whenever no prediction was made for this sample (the first, after a restart or a
//!   skipped sample, `arm.predict_gravity = false`) they are computed exactly at q, in the path.
//!   The joint law needs no kinematics for its torques. Allocation-free after [`Impedance::new`]
//!   (its scratch is preallocated; `tests/arm_alloc.rs`).
//! - A real driver sees the same law: nothing here reads the plant's truth.

use crate::cycle::JointsInput;
use flexjoint_arm::{ArmModel, ArmWorkspace};
use flexjoint_common::config::{ArmScenario, Config};
use nalgebra::{DMatrix, Matrix3, Matrix6, Rotation3, Vector3, Vector6};

/// Regularisation of J Jᵀ in the null-space projector.
const NULLSPACE_REGULARISATION: f64 = 1e-6;

/// (J Jᵀ + ε 1)⁻¹ of a 6 x N Jacobian, the null-space projector's ([`NULLSPACE_REGULARISATION`]);
/// None if it is not positive definite. Allocation-free.
fn jjt_inverse(j: &DMatrix<f64>) -> Option<Matrix6<f64>> {
    let mut jjt = Matrix6::<f64>::identity() * NULLSPACE_REGULARISATION;
    for r in 0..6 {
        for c in 0..6 {
            jjt[(r, c)] += (0..j.ncols()).map(|i| j[(r, i)] * j[(c, i)]).sum::<f64>();
        }
    }
    jjt.cholesky().map(|ch| ch.inverse())
}

/// The minimum-jerk profile s(t) in [0, 1] from `t0_s` over `duration_s`, and its rate [1/s].
pub fn minimum_jerk(t_s: f64, t0_s: f64, duration_s: f64) -> (f64, f64) {
    let tau = ((t_s - t0_s) / duration_s).clamp(0.0, 1.0);
    let (t2, t3) = (tau * tau, tau * tau * tau);
    let s = t3 * (10.0 - 15.0 * tau + 6.0 * t2);
    let ds =
        if (0.0..1.0).contains(&tau) && tau > 0.0 { 30.0 * t2 * (1.0 - tau) * (1.0 - tau) / duration_s } else { 0.0 };
    (s, ds)
}

/// Which impedance, with its gains.
#[derive(Debug, Clone)]
enum Law {
    /// Joint impedance: K_q, D_q per joint, and the move's target (None: hold).
    Joint { k: Vec<f64>, d: Vec<f64>, target: Option<Vec<f64>> },
    /// Cartesian impedance: stiffness and damping per axis (x, y, z, rx, ry, rz), the null space's
    /// stiffness and per-joint damping, and the move's shift (None: hold).
    Cartesian { k: Vector6<f64>, d: Vector6<f64>, k_null: f64, d_null: Vec<f64>, shift: Option<Vector3<f64>> },
}

/// The start the references are taken from (the first plausible sample).
#[derive(Debug, Clone)]
struct Start {
    /// Taken (false until the first sample).
    taken: bool,
    q_rad: Vec<f64>,
    tip_m: Vector3<f64>,
    tip_rot: Matrix3<f64>,
}

/// The Cartesian law's kinematics at the predicted angles of the next sample
/// ([`Impedance::prepare_next`]), preallocated.
#[derive(Debug, Clone)]
struct Predicted {
    q_rad: Vec<f64>,
    tip_m: Vector3<f64>,
    tip_rot: Matrix3<f64>,
    /// J(q̂), 6 x N.
    jacobian: DMatrix<f64>,
    /// (J Jᵀ + ε)⁻¹ at q̂ (more than 6 joints; None if not invertible).
    jjt_inv: Option<Matrix6<f64>>,
}

/// An impedance outer loop (module docs). Build with [`Impedance::new`] (allocates), then
/// [`Impedance::add_torques`] once per sample and [`Impedance::prepare_next`] after its command
/// has gone out (both allocation-free).
#[derive(Debug, Clone)]
pub struct Impedance {
    law: Law,
    move_start_s: f64,
    move_duration_s: f64,
    start: Start,
    /// The last sample's tip reference [m] (root frame).
    tip_ref_m: Vector3<f64>,
    /// Scratch: the null-space torque, and the joint reference of the last sample.
    null_nm: Vec<f64>,
    q_ref_rad: Vec<f64>,
    /// The kinematics predicted for the next sample (Cartesian law).
    predicted: Predicted,
}

impl Impedance {
    /// The impedance of `cfg`'s scenario on `model` (the controller's own), or None unless the
    /// scenario is one of `hold`, `joint-move`, `cartesian-hold`, `cartesian-move`. The config
    /// was validated (every key a scenario needs is there).
    pub fn new(cfg: &Config, model: &ArmModel) -> Option<Self> {
        let arm = cfg.arm.as_ref()?;
        let s = &cfg.scenario;
        let n = model.dof();
        let q_nom = cfg.nominal_pose_rad();
        let mut ws = model.workspace();
        let m = model.mass_matrix(&mut ws, &q_nom).clone();
        let law = if s.arm_scenario.joint_impedance() {
            let k: Vec<f64> = arm.joints.iter().map(|j| j.impedance_stiffness_nm_per_rad.unwrap_or(0.0)).collect();
            let d = arm
                .joints
                .iter()
                .zip(&k)
                .enumerate()
                .map(|(i, (j, k))| j.impedance_damping_nms_per_rad.unwrap_or_else(|| 2.0 * (k * m[(i, i)]).sqrt()))
                .collect();
            let target = (s.arm_scenario == ArmScenario::JointMove).then(|| s.target_link_angles_rad.clone());
            Law::Joint { k, d, target }
        } else if s.arm_scenario.cartesian_impedance() {
            let c = &arm.cartesian;
            let k = Vector6::new(
                c.stiffness_n_per_m,
                c.stiffness_n_per_m,
                c.stiffness_n_per_m,
                c.rotational_stiffness_nm_per_rad,
                c.rotational_stiffness_nm_per_rad,
                c.rotational_stiffness_nm_per_rad,
            );
            // Apparent mass along each axis at the nominal pose: 1 / (J M^-1 J^T)_ii.
            let (_, j) = model.tip_jacobian(&mut ws, &q_nom);
            let mobility =
                j * m.clone().try_inverse().unwrap_or_else(|| nalgebra::DMatrix::zeros(n, n)) * j.transpose();
            let d = Vector6::from_fn(|i, _| {
                let mob = mobility[(i, i)];
                if mob > 0.0 { 2.0 * c.damping_ratio * (k[i] / mob).sqrt() } else { 0.0 }
            });
            let d_null = (0..n)
                .map(|i| 2.0 * c.nullspace_damping_ratio * (c.nullspace_stiffness_nm_per_rad * m[(i, i)]).sqrt())
                .collect();
            let shift = (s.arm_scenario == ArmScenario::CartesianMove)
                .then(|| Vector3::new(s.tip_move_m[0], s.tip_move_m[1], s.tip_move_m[2]));
            Law::Cartesian { k, d, k_null: c.nullspace_stiffness_nm_per_rad, d_null, shift }
        } else {
            return None;
        };
        Some(Self {
            law,
            move_start_s: s.move_start_s,
            move_duration_s: s.move_duration_s,
            start: Start { taken: false, q_rad: vec![0.0; n], tip_m: Vector3::zeros(), tip_rot: Matrix3::identity() },
            tip_ref_m: Vector3::zeros(),
            null_nm: vec![0.0; n],
            q_ref_rad: vec![0.0; n],
            predicted: Predicted {
                q_rad: vec![0.0; n],
                tip_m: Vector3::zeros(),
                tip_rot: Matrix3::identity(),
                jacobian: DMatrix::zeros(6, n),
                jjt_inv: None,
            },
        })
    }

    /// Off the sample-to-command path, after the last sample's command has gone out: the Cartesian
    /// law's kinematics at `q_pred_rad`, the angles predicted for the next sample (module docs), for
    /// [`Self::add_torques`] to correct to that sample's q. Nothing for the joint law.
    /// Allocation-free.
    pub fn prepare_next(&mut self, model: &ArmModel, ws: &mut ArmWorkspace, q_pred_rad: &[f64]) {
        if !matches!(self.law, Law::Cartesian { .. }) {
            return;
        }
        let p = &mut self.predicted;
        let (tip, j) = model.tip_jacobian(ws, q_pred_rad);
        p.jacobian.copy_from(j);
        (p.tip_m, p.tip_rot) = (tip.pos, tip.rot);
        p.q_rad.copy_from_slice(q_pred_rad);
        p.jjt_inv = if q_pred_rad.len() > 6 { jjt_inverse(&p.jacobian) } else { None };
    }

    /// The law linearised at the pose `q_rad`, its diagonal in joint space: per joint the stiffness
    /// K_ii [Nm/rad] and damping D_ii [Nm s/rad] the impedance adds to that joint's desired torque
    /// (τd,i ≈ … − K_ii q_i − D_ii q'_i). Joint law: K_q, D_q. Cartesian law: the diagonals of
    /// Jᵀ K J + P K_n and Jᵀ D J + P D_n, P the null-space projector (more than 6 joints; the
    /// force's own geometric stiffness, zero at rest out of contact, is left out). What the
    /// stability rule puts into each joint's loop (`flexjoint_sim::analysis`). Allocates.
    pub fn joint_space_gains(&self, model: &ArmModel, q_rad: &[f64]) -> (Vec<f64>, Vec<f64>) {
        match &self.law {
            Law::Joint { k, d, .. } => (k.clone(), d.clone()),
            Law::Cartesian { k, d, k_null, d_null, .. } => {
                let n = q_rad.len();
                let mut ws = model.workspace();
                let j = model.tip_jacobian(&mut ws, q_rad).1.clone();
                let diag = |g: &Vector6<f64>, i: usize| (0..6).map(|r| j[(r, i)] * j[(r, i)] * g[r]).sum::<f64>();
                let mut stiffness: Vec<f64> = (0..n).map(|i| diag(k, i)).collect();
                let mut damping: Vec<f64> = (0..n).map(|i| diag(d, i)).collect();
                if n > 6 {
                    // P = 1 - Jᵀ (J Jᵀ + eps)⁻¹ J, as `add_torques` projects.
                    if let Some(inv) = jjt_inverse(&j) {
                        let p = DMatrix::identity(n, n) - j.transpose() * inv * &j;
                        for i in 0..n {
                            stiffness[i] += p[(i, i)] * k_null;
                            damping[i] += p[(i, i)] * d_null[i];
                        }
                    }
                }
                (stiffness, damping)
            }
        }
    }

    /// The law's torques [Nm] (gravity not included) with the arm at rest at `q_rad`, the start
    /// taken at `start_q_rad` and the references held at fraction `s` of the move's path (0: the
    /// start, 1: the target; no reference velocity, as when the move has ended there): what the
    /// stability rule solves for the law's equilibria along a move
    /// (`flexjoint_sim::analysis::rule_poses`). The law itself computes them ([`Self::add_torques`]
    /// on a copy whose move ends at that fraction). Off the real-time path: allocates.
    pub fn rest_torques(&self, model: &ArmModel, start_q_rad: &[f64], q_rad: &[f64], s: f64) -> Vec<f64> {
        let mut law = self.clone();
        match &mut law.law {
            Law::Joint { target: Some(t), .. } => {
                for (t, &q0) in t.iter_mut().zip(start_q_rad) {
                    *t = q0 + s * (*t - q0);
                }
            }
            Law::Cartesian { shift: Some(dx), .. } => *dx *= s,
            _ => {}
        }
        let n = q_rad.len();
        let (mut ws, zeros, mut tau) = (model.workspace(), vec![0.0; n], vec![0.0; n]);
        fn at_rest<'a>(t_s: f64, q: &'a [f64], zeros: &'a [f64]) -> JointsInput<'a> {
            JointsInput {
                t_s,
                tau_nm: zeros,
                link_angle_rad: q,
                link_velocity_rad_s: zeros,
                motor_velocity_rad_s: zeros,
            }
        }
        // The first call takes the start; the second is after the move's end (s = 1, no rate).
        law.start.taken = false;
        law.add_torques(model, &mut ws, &at_rest(f64::NEG_INFINITY, start_q_rad, &zeros), false, &mut tau);
        tau.fill(0.0);
        let after_s = self.move_start_s + self.move_duration_s + 1.0;
        law.add_torques(model, &mut ws, &at_rest(after_s, q_rad, &zeros), false, &mut tau);
        tau
    }

    /// The last sample's tip reference [m] (root frame): the Cartesian reference, or the tip of the
    /// joint reference.
    pub fn tip_ref_m(&self) -> Vector3<f64> {
        self.tip_ref_m
    }

    /// Add the impedance torques for sample `x` to `tau_d_nm` (which holds g(q) and any step),
    /// with `model`/`ws` the controller's own model at work; `predicted`: [`Self::prepare_next`]
    /// ran for this sample's predicted angles (the caller matched its time: `crate::arm`), else
    /// the kinematics are computed at `x`'s q. `x`'s link angles must be finite. The first call takes the start pose
    /// from `x`. Allocation-free.
    pub fn add_torques(
        &mut self,
        model: &ArmModel,
        ws: &mut ArmWorkspace,
        x: &JointsInput<'_>,
        predicted: bool,
        tau_d_nm: &mut [f64],
    ) {
        let q = x.link_angle_rad;
        let qd = x.link_velocity_rad_s;
        let p = &self.predicted;
        // (The first sample is never predicted: its pose becomes the references' start.)
        let (tip_pos, tip_rot, j, jjt_inv) = if predicted && self.start.taken {
            // First order from q̂ to q (module docs): x = x̂ + J_v δq, R = exp([J_ω δq]×) R̂.
            let (mut dx, mut dphi) = (Vector3::<f64>::zeros(), Vector3::<f64>::zeros());
            for (c, (&qi, &qp)) in q.iter().zip(&p.q_rad).enumerate() {
                let dq = qi - qp;
                for r in 0..3 {
                    dx[r] += p.jacobian[(r, c)] * dq;
                    dphi[r] += p.jacobian[(r + 3, c)] * dq;
                }
            }
            let rot = Rotation3::new(dphi).into_inner() * p.tip_rot;
            (p.tip_m + dx, rot, &p.jacobian, p.jjt_inv)
        } else {
            let (tip, j) = model.tip_jacobian(ws, q);
            let inv = match &self.law {
                Law::Cartesian { .. } if q.len() > 6 => jjt_inverse(j),
                _ => None,
            };
            (tip.pos, tip.rot, j, inv)
        };
        let start = &mut self.start;
        if !start.taken {
            start.q_rad.copy_from_slice(q);
            (start.tip_m, start.tip_rot, start.taken) = (tip_pos, tip_rot, true);
        }
        let (s, ds) = minimum_jerk(x.t_s, self.move_start_s, self.move_duration_s);
        match &self.law {
            Law::Joint { k, d, target } => {
                for i in 0..q.len() {
                    let (span, q0) = (target.as_ref().map_or(0.0, |t| t[i] - start.q_rad[i]), start.q_rad[i]);
                    let (q_ref, qd_ref) = (q0 + s * span, ds * span);
                    self.q_ref_rad[i] = q_ref;
                    tau_d_nm[i] += k[i] * (q_ref - q[i]) + d[i] * (qd_ref - qd[i]);
                }
                // The tip of the joint reference (after the torques: it reuses the workspace).
                self.tip_ref_m = model.tip_pose(ws, &self.q_ref_rad).pos;
            }
            Law::Cartesian { k, d, k_null, d_null, shift } => {
                let (x_ref, v_ref) = match shift {
                    Some(dx) => (start.tip_m + dx * s, dx * ds),
                    None => (start.tip_m, Vector3::zeros()),
                };
                self.tip_ref_m = x_ref;
                let e_pos = x_ref - tip_pos;
                let e_rot = Rotation3::from_matrix_unchecked(start.tip_rot * tip_rot.transpose()).scaled_axis();
                let mut twist = Vector6::<f64>::zeros();
                for (c, &w) in qd.iter().enumerate() {
                    for r in 0..6 {
                        twist[r] += j[(r, c)] * w;
                    }
                }
                let mut f = Vector6::<f64>::zeros();
                for r in 0..3 {
                    f[r] = k[r] * e_pos[r] - d[r] * (twist[r] - v_ref[r]);
                    f[r + 3] = k[r + 3] * e_rot[r] - d[r + 3] * twist[r + 3];
                }
                let n = q.len();
                for (c, t) in tau_d_nm.iter_mut().enumerate() {
                    *t += (0..6).map(|r| j[(r, c)] * f[r]).sum::<f64>();
                }
                if n > 6 {
                    // tau0 - J^T (J J^T + eps)^-1 J tau0: no force at the tip.
                    for (i, t0) in self.null_nm.iter_mut().enumerate() {
                        *t0 = k_null * (start.q_rad[i] - q[i]) - d_null[i] * qd[i];
                    }
                    let mut y = Vector6::<f64>::zeros();
                    for r in 0..6 {
                        y[r] = (0..n).map(|i| j[(r, i)] * self.null_nm[i]).sum::<f64>();
                    }
                    if let Some(z) = jjt_inv.map(|inv| inv * y) {
                        for (i, t) in tau_d_nm.iter_mut().enumerate() {
                            *t += self.null_nm[i] - (0..6).map(|r| j[(r, i)] * z[r]).sum::<f64>();
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_minimum_jerk_profile_starts_and_ends_at_rest() {
        let (t0, t) = (0.5, 2.0);
        assert_eq!(minimum_jerk(0.0, t0, t), (0.0, 0.0));
        assert_eq!(minimum_jerk(t0, t0, t), (0.0, 0.0));
        assert_eq!(minimum_jerk(t0 + t, t0, t), (1.0, 0.0));
        assert_eq!(minimum_jerk(9.0, t0, t), (1.0, 0.0));
        let (s, ds) = minimum_jerk(t0 + 0.5 * t, t0, t);
        assert!((s - 0.5).abs() < 1e-15);
        // The peak rate of 10 tau^3 - 15 tau^4 + 6 tau^5 is 15/8 at the middle.
        assert!((ds - 15.0 / 8.0 / t).abs() < 1e-12, "{ds}");
        // The rate is the derivative of the position.
        let h = 1e-6;
        for tt in [0.7, 1.1, 1.9, 2.4] {
            let num = (minimum_jerk(tt + h, t0, t).0 - minimum_jerk(tt - h, t0, t).0) / (2.0 * h);
            assert!((num - minimum_jerk(tt, t0, t).1).abs() < 1e-8);
        }
    }
}
