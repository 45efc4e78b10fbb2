//! The rigid-body dynamics of a fixed-base serial chain of N revolute joints:
//! `M(q) q'' + C(q, q') q' + g(q) = tau`.
//!
//! # Algorithms, and why these
//! - **RNEA** (recursive Newton–Euler, Featherstone RBDA Table 5.1) for inverse dynamics
//!   `tau = ID(q, q', q'')`, O(N). Gravity enters as a fictitious upward acceleration of the
//!   base, `a_0 = −[0; g]`, so `g(q) = ID(q, 0, 0)` and `C(q, q') q' + g(q) = ID(q, q', 0)` (the
//!   bias torques) fall out of the same pass; `C(q, q') q'` alone is the pass with gravity off,
//!   which equals `ID(q, q', 0) − g(q)` exactly.
//! - **CRBA** (composite rigid body, RBDA Table 6.2) for the joint-space inertia `M(q)`, O(N²).
//! - **Forward dynamics** `q'' = M⁻¹ (tau − C q' − g)` by CRBA + RNEA + an in-place Cholesky
//!   factorisation `M = L Lᵀ`, O(N³) in the factorisation, rather than the O(N) articulated-body
//!   algorithm (ABA): for N ≤ ~9 CRBA + Cholesky costs no more than ABA (RBDA §6.6), the
//!   controller and the energy need `M(q)` anyway, and a failed Cholesky pivot is a direct,
//!   named test that `M(q)` is positive definite (a NaN state or a broken model) instead of a
//!   silent division in ABA. Pinocchio's ABA is the independent check in the tests.
//! - **Energies**: kinetic `½ Σ vᵢᵀ Iᵢ vᵢ` from the body velocities (not from `M`, so that
//!   `½ q'ᵀ M q'` is a check) and potential `U = −Σ mᵢ gᵀ cᵢ` (cᵢ the centre of mass in the base
//!   frame; zero at the base's origin, Pinocchio's convention).
//!
//! # Frames (docs/ARM.md)
//! Body i is the URDF link that revolute joint i moves, with every link fixed to it folded in
//! (see [`crate::urdf`]); its frame is that joint's child-link frame, so the joint axis `aᵢ` is
//! constant in it and the joint's motion subspace is `Sᵢ = [aᵢ; 0]`. Body 0 is the fixed base (the
//! URDF's root link and everything rigidly attached to it); gravity is given in its frame.
//!
//! # Allocation
//! Every method takes an [`ArmWorkspace`] made once by [`ArmModel::workspace`] and allocates
//! nothing: per-body values are fixed-size nalgebra types on the stack or in the workspace's
//! vectors, `M` lives in a preallocated `DMatrix`, and the Cholesky factorisation and the
//! triangular solves are written out in place (nalgebra's `cholesky()` consumes and allocates).
//! A counting-allocator test (`tests/alloc.rs`) checks zero allocations for N = 7.

use nalgebra::{DMatrix, Matrix3, Vector3};

use crate::spatial::{Force, Motion, SpatialInertia, Transform, skew};

/// Standard gravity used when none is given [m/s²] (the config's default `gravity_m_per_s2`).
pub const DEFAULT_GRAVITY_M_PER_S2: f64 = 9.81;

/// Position, velocity and effort limits of a joint as the URDF gives them. The model exposes them;
/// the simulated plant (`flexjoint_sim::arm`) enforces them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lowest position in rad (−∞ for a continuous joint).
    pub lower_rad: f64,
    /// Highest position in rad (+∞ for a continuous joint).
    pub upper_rad: f64,
    /// Largest joint torque in Nm (the URDF's `effort`; 0 if not given).
    pub effort_nm: f64,
    /// Largest speed [rad/s] (the URDF's `velocity`; 0 if not given).
    pub velocity_rad_per_s: f64,
}

impl JointLimits {
    /// True if `q_rad` lies within [lower, upper].
    pub fn contains(&self, q_rad: f64) -> bool {
        (self.lower_rad..=self.upper_rad).contains(&q_rad)
    }
}

/// One degree of freedom: a revolute (or continuous) joint of the chain.
#[derive(Debug, Clone, PartialEq)]
pub struct JointInfo {
    /// The URDF joint's name.
    pub name: String,
    /// The URDF link it moves (the first link of body i).
    pub child_link: String,
    /// True for a URDF `continuous` joint (no position limits).
    pub continuous: bool,
    /// Unit rotation axis in the body's frame (the URDF `<axis>`, normalised).
    pub axis: Vector3<f64>,
    /// Limits from the URDF.
    pub limits: JointLimits,
}

/// A moving body: its joint and its (folded) inertia.
#[derive(Debug, Clone)]
pub(crate) struct Body {
    /// The joint frame in the parent body's frame at q = 0 (fixed joints between folded in).
    pub(crate) tree: Transform,
    /// Unit joint axis in the joint (= body) frame.
    pub(crate) axis: Vector3<f64>,
    /// Inertia in the body frame, every rigidly attached link included.
    pub(crate) inertia: SpatialInertia,
    // Precomputed for R(q) = R_T Rot(a, q) = c R_T + s R_T [a]x + (1 - c) R_T a a^T (Rodrigues).
    rt: Matrix3<f64>,
    rt_skew: Matrix3<f64>,
    rt_aat: Matrix3<f64>,
}

impl Body {
    pub(crate) fn new(tree: Transform, axis: Vector3<f64>, inertia: SpatialInertia) -> Self {
        let rt = tree.rot;
        Body { tree, axis, inertia, rt, rt_skew: rt * skew(&axis), rt_aat: rt * (axis * axis.transpose()) }
    }

    /// The body's pose in its parent's frame at joint angle `q_rad`.
    #[inline]
    fn transform(&self, q_rad: f64) -> Transform {
        let (s, c) = q_rad.sin_cos();
        Transform { rot: self.rt * c + self.rt_skew * s + self.rt_aat * (1.0 - c), pos: self.tree.pos }
    }
}

/// Why forward dynamics failed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    /// The Cholesky factorisation of M(q) met a non-positive (or non-finite) pivot: M is not
    /// positive definite at this q, which for a loaded model means a non-finite state.
    #[error("the mass matrix is not positive definite at this configuration (pivot {joint}); is the state finite?")]
    MassMatrixNotPositiveDefinite {
        /// Index of the failing pivot (0-based joint).
        joint: usize,
    },
}

/// The rigid-body model of the arm: N moving bodies, their joints, and gravity. Immutable after
/// loading; share it, and give each user its own [`ArmWorkspace`].
#[derive(Debug, Clone)]
pub struct ArmModel {
    pub(crate) name: String,
    pub(crate) root_link: String,
    pub(crate) tip_link: String,
    pub(crate) bodies: Vec<Body>,
    pub(crate) joints: Vec<JointInfo>,
    pub(crate) locked_joints: Vec<String>,
    pub(crate) gravity_m_per_s2: Vector3<f64>,
    /// The tip link's frame in the last body's frame (fixed joints after the last degree of
    /// freedom composed; the identity when the tip link is the last joint's child).
    pub(crate) tip_offset: Transform,
}

/// Preallocated scratch space for N bodies: every [`ArmModel`] method writes only here.
#[derive(Debug, Clone)]
pub struct ArmWorkspace {
    x: Vec<Transform>,
    v: Vec<Motion>,
    a: Vec<Motion>,
    f: Vec<Force>,
    ic: Vec<SpatialInertia>,
    mass: DMatrix<f64>,
    chol: DMatrix<f64>,
    rhs: Vec<f64>,
    /// Every body's pose in the base frame (the last [`ArmModel::tip_jacobian`] or
    /// [`ArmModel::body_poses`]).
    pose: Vec<Transform>,
    /// The tip Jacobian, 6 x N (rows: linear velocity of the tip origin, then angular velocity).
    jac: DMatrix<f64>,
}

impl ArmWorkspace {
    /// The mass matrix of the last [`ArmModel::mass_matrix`] or [`ArmModel::forward_dynamics`]
    /// call.
    pub fn last_mass_matrix(&self) -> &DMatrix<f64> {
        &self.mass
    }
}

impl ArmModel {
    /// Number of degrees of freedom N (revolute joints of the chain).
    pub fn dof(&self) -> usize {
        self.bodies.len()
    }
    /// The URDF's robot name.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// The root link (the fixed base).
    pub fn root_link(&self) -> &str {
        &self.root_link
    }
    /// The tip link of the chain.
    pub fn tip_link(&self) -> &str {
        &self.tip_link
    }
    /// The N joints in chain order (root to tip).
    pub fn joints(&self) -> &[JointInfo] {
        &self.joints
    }
    /// Movable URDF joints that are not degrees of freedom (prismatic, off-chain revolute,
    /// ...): locked at zero and treated as fixed.
    pub fn locked_joints(&self) -> &[String] {
        &self.locked_joints
    }
    /// Mass of body i in kg (the link joint i moves plus everything fixed to it).
    pub fn body_mass_kg(&self, i: usize) -> f64 {
        self.bodies[i].inertia.mass
    }
    /// Inertia of body i in its own frame (the child-link frame of joint i).
    pub fn body_inertia(&self, i: usize) -> &SpatialInertia {
        &self.bodies[i].inertia
    }
    /// The gravity vector in the base frame [m/s²].
    pub fn gravity_m_per_s2(&self) -> Vector3<f64> {
        self.gravity_m_per_s2
    }
    /// Gravity `gravity_m_per_s2` given as a vector in the base frame.
    pub fn with_gravity(mut self, gravity_m_per_s2: Vector3<f64>) -> Self {
        self.gravity_m_per_s2 = gravity_m_per_s2;
        self
    }
    /// Gravity of magnitude `g_m_per_s2` along −z of the base frame (the config's
    /// `gravity_m_per_s2`).
    pub fn with_gravity_magnitude(self, g_m_per_s2: f64) -> Self {
        self.with_gravity(Vector3::new(0.0, 0.0, -g_m_per_s2))
    }

    /// Scratch space for this model's N (the only allocation; do it once).
    pub fn workspace(&self) -> ArmWorkspace {
        let n = self.dof();
        ArmWorkspace {
            x: vec![Transform::IDENTITY; n],
            v: vec![Motion::ZERO; n],
            a: vec![Motion::ZERO; n],
            f: vec![Force::ZERO; n],
            ic: vec![SpatialInertia::ZERO; n],
            mass: DMatrix::zeros(n, n),
            chol: DMatrix::zeros(n, n),
            rhs: vec![0.0; n],
            pose: vec![Transform::IDENTITY; n],
            jac: DMatrix::zeros(6, n),
        }
    }

    #[inline]
    fn check_len(&self, what: &str, len: usize) {
        assert_eq!(len, self.dof(), "{what} has {len} entries, the arm has {} joints", self.dof());
    }

    #[inline]
    fn update_transforms(&self, ws: &mut ArmWorkspace, q_rad: &[f64]) {
        self.check_len("q", q_rad.len());
        assert_eq!(ws.x.len(), self.dof(), "the workspace was made for an arm of {} joints", ws.x.len());
        for ((x, b), &q) in ws.x.iter_mut().zip(&self.bodies).zip(q_rad) {
            *x = b.transform(q);
        }
    }

    /// RNEA with the transforms already in `ws.x`; `None` velocity/acceleration means zero.
    fn rnea_pass(
        &self,
        ws: &mut ArmWorkspace,
        qd: Option<&[f64]>,
        qdd: Option<&[f64]>,
        gravity: &Vector3<f64>,
        tau_nm: &mut [f64],
    ) {
        let n = self.dof();
        self.check_len("tau", tau_nm.len());
        // The base "accelerates upwards" at -g: gravity acts on every body through a_0.
        let mut v_parent = Motion::ZERO;
        let mut a_parent = Motion { ang: Vector3::zeros(), lin: -gravity };
        for i in 0..n {
            let b = &self.bodies[i];
            let x = &ws.x[i];
            let qd_i = qd.map_or(0.0, |v| v[i]);
            let qdd_i = qdd.map_or(0.0, |a| a[i]);
            let s_qd = b.axis * qd_i;
            let mut v = x.motion_to_child(&v_parent);
            v.ang += s_qd;
            let mut a = x.motion_to_child(&a_parent).add(&v.cross_rotation(&s_qd));
            a.ang += b.axis * qdd_i;
            let iv = b.inertia.mul_motion(&v);
            ws.f[i] = b.inertia.mul_motion(&a).add(&v.cross_force(&iv));
            ws.v[i] = v;
            ws.a[i] = a;
            v_parent = v;
            a_parent = a;
        }
        for i in (0..n).rev() {
            let f = ws.f[i];
            tau_nm[i] = self.bodies[i].axis.dot(&f.ang);
            if i > 0 {
                let fp = ws.x[i].force_to_parent(&f);
                ws.f[i - 1] = ws.f[i - 1].add(&fp);
            }
        }
    }

    /// Inverse dynamics (RNEA): the joint torques `tau = M(q) q'' + C(q, q') q' + g(q)` (Nm) that
    /// produce the accelerations `qdd_rad_per_s2` at (q, q'). Panics if a slice's length is not N.
    pub fn inverse_dynamics(
        &self,
        ws: &mut ArmWorkspace,
        q_rad: &[f64],
        qd_rad_per_s: &[f64],
        qdd_rad_per_s2: &[f64],
        tau_nm: &mut [f64],
    ) {
        self.check_len("q'", qd_rad_per_s.len());
        self.check_len("q''", qdd_rad_per_s2.len());
        self.update_transforms(ws, q_rad);
        self.rnea_pass(ws, Some(qd_rad_per_s), Some(qdd_rad_per_s2), &self.gravity_m_per_s2, tau_nm);
    }

    /// The gravity torques g(q) = RNEA(q, 0, 0) (Nm): what the joints must apply to hold q.
    pub fn gravity_torques(&self, ws: &mut ArmWorkspace, q_rad: &[f64], g_nm: &mut [f64]) {
        self.update_transforms(ws, q_rad);
        self.rnea_pass(ws, None, None, &self.gravity_m_per_s2, g_nm);
    }

    /// The bias torques `C(q, q') q' + g(q)` = RNEA(q, q', 0) (Nm).
    pub fn bias_torques(&self, ws: &mut ArmWorkspace, q_rad: &[f64], qd_rad_per_s: &[f64], bias_nm: &mut [f64]) {
        self.check_len("q'", qd_rad_per_s.len());
        self.update_transforms(ws, q_rad);
        self.rnea_pass(ws, Some(qd_rad_per_s), None, &self.gravity_m_per_s2, bias_nm);
    }

    /// The Coriolis and centrifugal torques `C(q, q') q'` in Nm (RNEA with gravity off, equal to
    /// RNEA(q, q', 0) − g(q)).
    pub fn coriolis_torques(&self, ws: &mut ArmWorkspace, q_rad: &[f64], qd_rad_per_s: &[f64], c_nm: &mut [f64]) {
        self.check_len("q'", qd_rad_per_s.len());
        self.update_transforms(ws, q_rad);
        self.rnea_pass(ws, Some(qd_rad_per_s), None, &Vector3::zeros(), c_nm);
    }

    /// CRBA with the transforms already in `ws.x`: M into `ws.mass`.
    fn crba_pass(&self, ws: &mut ArmWorkspace) {
        let n = self.dof();
        for (ic, b) in ws.ic.iter_mut().zip(&self.bodies) {
            *ic = b.inertia;
        }
        for i in (0..n).rev() {
            if i > 0 {
                let ip = ws.x[i].inertia_to_parent(&ws.ic[i]);
                ws.ic[i - 1] = ws.ic[i - 1].add(&ip);
            }
            // F = Ic_i S_i, carried down the chain as a force: M_ij = S_j^T (X^T ... F).
            let mut f = ws.ic[i].mul_rotation(&self.bodies[i].axis);
            ws.mass[(i, i)] = self.bodies[i].axis.dot(&f.ang);
            let mut j = i;
            while j > 0 {
                f = ws.x[j].force_to_parent(&f);
                j -= 1;
                let m = self.bodies[j].axis.dot(&f.ang);
                ws.mass[(i, j)] = m;
                ws.mass[(j, i)] = m;
            }
        }
    }

    /// The joint-space inertia (mass) matrix M(q) [kg m²] by CRBA, symmetric, in `ws`.
    pub fn mass_matrix<'w>(&self, ws: &'w mut ArmWorkspace, q_rad: &[f64]) -> &'w DMatrix<f64> {
        self.update_transforms(ws, q_rad);
        self.crba_pass(ws);
        &ws.mass
    }

    /// Forward dynamics: `q'' = M(q)⁻¹ (tau − C(q, q') q' − g(q))` [rad/s²], by CRBA + RNEA +
    /// Cholesky. `ws.last_mass_matrix()` holds M(q) afterwards.
    pub fn forward_dynamics(
        &self,
        ws: &mut ArmWorkspace,
        q_rad: &[f64],
        qd_rad_per_s: &[f64],
        tau_nm: &[f64],
        qdd_rad_per_s2: &mut [f64],
    ) -> Result<(), DynamicsError> {
        self.check_len("q'", qd_rad_per_s.len());
        self.check_len("tau", tau_nm.len());
        self.check_len("q''", qdd_rad_per_s2.len());
        self.update_transforms(ws, q_rad);
        self.crba_pass(ws);
        // Bias torques into q'' (as scratch), then rhs = tau - bias.
        self.rnea_pass(ws, Some(qd_rad_per_s), None, &self.gravity_m_per_s2, qdd_rad_per_s2);
        for ((r, &t), &b) in ws.rhs.iter_mut().zip(tau_nm).zip(qdd_rad_per_s2.iter()) {
            *r = t - b;
        }
        ws.chol.copy_from(&ws.mass);
        cholesky_in_place(&mut ws.chol)?;
        cholesky_solve_in_place(&ws.chol, &mut ws.rhs);
        qdd_rad_per_s2.copy_from_slice(&ws.rhs);
        Ok(())
    }

    /// Kinetic energy `½ Σ vᵢᵀ Iᵢ vᵢ` in J (equal to `½ q'ᵀ M(q) q'`).
    pub fn kinetic_energy(&self, ws: &mut ArmWorkspace, q_rad: &[f64], qd_rad_per_s: &[f64]) -> f64 {
        self.check_len("q'", qd_rad_per_s.len());
        self.update_transforms(ws, q_rad);
        let mut v = Motion::ZERO;
        let mut e = 0.0;
        for ((b, x), &qd) in self.bodies.iter().zip(&ws.x).zip(qd_rad_per_s) {
            v = x.motion_to_child(&v);
            v.ang += b.axis * qd;
            e += b.inertia.mul_motion(&v).dot(&v);
        }
        0.5 * e
    }

    /// Potential energy of gravity `U = −Σ mᵢ gᵀ cᵢ` (J), cᵢ body i's centre of mass in the base
    /// frame (zero at the base frame's origin; the fixed base itself is not counted).
    pub fn potential_energy(&self, ws: &mut ArmWorkspace, q_rad: &[f64]) -> f64 {
        self.update_transforms(ws, q_rad);
        let mut pose = Transform::IDENTITY;
        let mut first_moment = Vector3::zeros();
        for (b, x) in self.bodies.iter().zip(&ws.x) {
            pose = pose.compose(x);
            // m c in the base frame = R h + m p.
            first_moment += pose.rot * b.inertia.h + pose.pos * b.inertia.mass;
        }
        -self.gravity_m_per_s2.dot(&first_moment)
    }

    /// The pose of body i's frame (the child-link frame of joint i) in the base frame at q.
    pub fn body_pose(&self, ws: &mut ArmWorkspace, q_rad: &[f64], i: usize) -> Transform {
        self.update_transforms(ws, q_rad);
        ws.x[..=i].iter().fold(Transform::IDENTITY, |pose, x| pose.compose(x))
    }

    /// The tip link's frame in the last body's frame (identity unless fixed joints follow the last
    /// revolute joint up to the configured tip link).
    pub fn tip_offset(&self) -> &Transform {
        &self.tip_offset
    }

    /// Every body's pose in the base frame at q, body 1 (joint 1's child link) first.
    pub fn body_poses<'w>(&self, ws: &'w mut ArmWorkspace, q_rad: &[f64]) -> &'w [Transform] {
        self.update_transforms(ws, q_rad);
        let mut pose = Transform::IDENTITY;
        for (p, x) in ws.pose.iter_mut().zip(&ws.x) {
            pose = pose.compose(x);
            *p = pose;
        }
        &ws.pose
    }

    /// Forward kinematics of the tip: the tip link's frame in the base (URDF root) frame at q.
    pub fn tip_pose(&self, ws: &mut ArmWorkspace, q_rad: &[f64]) -> Transform {
        let n = self.dof();
        self.body_poses(ws, q_rad)[n - 1].compose(&self.tip_offset)
    }

    /// The tip's pose and its geometric Jacobian at q: `J` (6 x N) maps q' to the tip's twist in
    /// the base frame, rows 0-2 the linear velocity of the tip frame's origin, rows 3-5 the
    /// angular velocity (Pinocchio's `LOCAL_WORLD_ALIGNED`, the robotics convention; note the
    /// order is the reverse of the spatial vectors' `[ω; v]`). Column i is `[zᵢ × (p_tip − pᵢ); zᵢ]`,
    /// zᵢ joint i's axis and pᵢ its frame's origin in the base frame. Allocation-free; the
    /// Jacobian lives in `ws` until its next use.
    pub fn tip_jacobian<'w>(&self, ws: &'w mut ArmWorkspace, q_rad: &[f64]) -> (Transform, &'w DMatrix<f64>) {
        let tip = self.tip_pose(ws, q_rad);
        for (i, (b, pose)) in self.bodies.iter().zip(&ws.pose).enumerate() {
            let z = pose.rot * b.axis;
            let v = z.cross(&(tip.pos - pose.pos));
            for r in 0..3 {
                ws.jac[(r, i)] = v[r];
                ws.jac[(r + 3, i)] = z[r];
            }
        }
        (tip, &ws.jac)
    }
}

/// In-place Cholesky `A = L Lᵀ` of a symmetric positive-definite matrix: L overwrites the lower
/// triangle (the upper triangle is left as it was and never read by the solve).
pub(crate) fn cholesky_in_place(a: &mut DMatrix<f64>) -> Result<(), DynamicsError> {
    let n = a.nrows();
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        // `!(d > 0)` also catches NaN.
        if !(d > 0.0 && d.is_finite()) {
            return Err(DynamicsError::MassMatrixNotPositiveDefinite { joint: j });
        }
        let l_jj = d.sqrt();
        a[(j, j)] = l_jj;
        for i in (j + 1)..n {
            let mut s = a[(i, j)];
            for k in 0..j {
                s -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = s / l_jj;
        }
    }
    Ok(())
}

/// Solve `L Lᵀ x = b` in place (b becomes x), L from [`cholesky_in_place`].
pub(crate) fn cholesky_solve_in_place(l: &DMatrix<f64>, b: &mut [f64]) {
    let n = b.len();
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[(i, k)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in (i + 1)..n {
            s -= l[(k, i)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_a_spd_system() {
        let a = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, -0.2, 0.5, -0.2, 2.0]);
        let x_true = [1.0, -2.0, 0.5];
        let mut b: Vec<f64> = (0..3).map(|i| (0..3).map(|j| a[(i, j)] * x_true[j]).sum()).collect();
        let mut l = a.clone();
        cholesky_in_place(&mut l).unwrap();
        cholesky_solve_in_place(&l, &mut b);
        for (x, t) in b.iter().zip(x_true) {
            assert!((x - t).abs() < 1e-14);
        }
    }

    #[test]
    fn cholesky_rejects_an_indefinite_matrix_and_nan() {
        let mut a = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert_eq!(cholesky_in_place(&mut a), Err(DynamicsError::MassMatrixNotPositiveDefinite { joint: 1 }));
        let mut a = DMatrix::from_row_slice(2, 2, &[f64::NAN, 0.0, 0.0, 1.0]);
        assert_eq!(cholesky_in_place(&mut a), Err(DynamicsError::MassMatrixNotPositiveDefinite { joint: 0 }));
    }
}
