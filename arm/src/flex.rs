//! The arm with a flexible joint (gear + torsion spring + motor) on every axis: the reduced Spong
//! model, integrated with fixed-step RK4.
//!
//! # Model (docs/ARM.md §2)
//! For joint i with gear ratio nᵢ, stiffness Kᵢ, rotor inertia J_m,i and viscous dampings
//! B_m,i (motor) and B_l,i (link):
//!
//! ```text
//! tau_i = K_i (theta_i / n_i - q_i)                                          joint (spring) torque
//! M(q) q'' + C(q, q') q' + g(q) = tau - B_l q' + tau_ext                      link side
//! J_m,i theta_i'' + B_m,i theta_i' + tau_i / n_i = tau_m,i + tau_ext_m,i      motor side
//! ```
//!
//! theta is the motor shaft angle (motor side of the gear), q the link angle. The motor feels the
//! joint torque divided by the ratio — `tau/n`, not `tau`, the correction of the paper's eq. (2)
//! that `flexjoint_plant_sim::joint` explains (docs/PHYSICS.md §1); with one joint this is exactly
//! that model (tested). *Reduced* (Spong 1987): the rotor's kinetic energy is `½ J_m theta'²`
//! alone, i.e. the gyroscopic coupling of each spinning rotor with the links' rotation is
//! neglected, as is usual for high gear ratios.
//!
//! With tau_m = tau_ext = 0 and no damping the total energy
//! `½ q'ᵀ M q' + U_g(q) + Σ ½ J_m theta'² + Σ ½ K (theta/n - q)²` is conserved ([`ArmEnergy`]).
//!
//! # Inputs and integration
//! Motor torques are held constant over a step (zero-order hold, as a 1 kHz controller's command
//! is). Torques from outside the model — a disturbance on the link side, a load on the motor
//! shaft — enter through [`ExternalTorques`], evaluated at each RK4 stage's time, so a disturbance
//! that is a function of time is integrated to RK4 accuracy (as `plant-sim` does with ρm(t)).
//! Every buffer is allocated by [`FlexibleArm::new`] / [`ArmState::zeros`]; a step allocates
//! nothing.

use crate::contact::ContactPlane;
use crate::model::{ArmModel, ArmWorkspace, DynamicsError};
use nalgebra::Vector3;

/// The physical parameters of one flexible joint (the names of the config's `[joint]` keys).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlexJointParams {
    /// n, gear ratio (motor turns per link turn) (-).
    pub gear_ratio: f64,
    /// K, joint (torque sensor) stiffness [Nm/rad].
    pub stiffness_nm_per_rad: f64,
    /// J_m, rotor inertia on the motor side [kg m²].
    pub motor_inertia_kgm2: f64,
    /// B_m, motor viscous damping [Nm s/rad].
    pub motor_damping_nms_per_rad: f64,
    /// B_l, link viscous damping [Nm s/rad].
    pub link_damping_nms_per_rad: f64,
}

impl FlexJointParams {
    /// The reflected rotor inertia n² J_m [kg m²].
    pub fn reflected_motor_inertia_kgm2(&self) -> f64 {
        self.gear_ratio * self.gear_ratio * self.motor_inertia_kgm2
    }
}

/// A joint parameter that is not physical.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlexParamsError {
    /// Not one parameter set per joint.
    #[error("{got} joint parameter sets for an arm with {expected} joints")]
    JointCount {
        /// N of the arm.
        expected: usize,
        /// Sets given.
        got: usize,
    },
    /// A value out of its range (gear ratio, stiffness, rotor inertia > 0; dampings ≥ 0; all finite).
    #[error("joint {joint} ({name}): {key} = {value} must be {range}")]
    OutOfRange {
        /// 0-based joint index.
        joint: usize,
        /// The URDF joint's name.
        name: String,
        /// The parameter (field) name.
        key: &'static str,
        /// Its value.
        value: f64,
        /// "> 0" or ">= 0".
        range: &'static str,
    },
}

/// The state of the flexible arm, also used for its time derivative (then the fields hold
/// q', q'', theta', theta''). Each vector has N entries, joint order of [`ArmModel::joints`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ArmState {
    /// Link angles q (rad).
    pub q_rad: Vec<f64>,
    /// Link velocities q' [rad/s].
    pub q_dot_rad_per_s: Vec<f64>,
    /// Motor angles theta (motor side of the gear) (rad).
    pub theta_rad: Vec<f64>,
    /// Motor velocities theta' [rad/s].
    pub theta_dot_rad_per_s: Vec<f64>,
}

impl ArmState {
    /// All zero, for N joints.
    pub fn zeros(n: usize) -> Self {
        ArmState {
            q_rad: vec![0.0; n],
            q_dot_rad_per_s: vec![0.0; n],
            theta_rad: vec![0.0; n],
            theta_dot_rad_per_s: vec![0.0; n],
        }
    }
    /// Number of joints.
    pub fn len(&self) -> usize {
        self.q_rad.len()
    }
    /// True for an arm of no joints.
    pub fn is_empty(&self) -> bool {
        self.q_rad.is_empty()
    }
    /// At rest at link angles `q_rad` with every spring unloaded: theta_i = n_i q_i.
    pub fn at_rest_unloaded(q_rad: &[f64], joints: &[FlexJointParams]) -> Self {
        let mut s = ArmState::zeros(q_rad.len());
        s.q_rad.copy_from_slice(q_rad);
        for ((th, q), p) in s.theta_rad.iter_mut().zip(q_rad).zip(joints) {
            *th = p.gear_ratio * q;
        }
        s
    }
    /// True if every component is finite.
    pub fn is_finite(&self) -> bool {
        self.parts().iter().all(|v| v.iter().all(|x| x.is_finite()))
    }
    fn parts(&self) -> [&Vec<f64>; 4] {
        [&self.q_rad, &self.q_dot_rad_per_s, &self.theta_rad, &self.theta_dot_rad_per_s]
    }
    fn parts_mut(&mut self) -> [&mut Vec<f64>; 4] {
        [&mut self.q_rad, &mut self.q_dot_rad_per_s, &mut self.theta_rad, &mut self.theta_dot_rad_per_s]
    }
    /// self = x + k d, in place.
    fn set_axpy(&mut self, x: &ArmState, k: f64, d: &ArmState) {
        for ((o, x), d) in self.parts_mut().into_iter().zip(x.parts()).zip(d.parts()) {
            for ((o, x), d) in o.iter_mut().zip(x.iter()).zip(d.iter()) {
                *o = x + k * d;
            }
        }
    }
    /// Copy another state of the same N (no allocation).
    pub fn copy_from(&mut self, other: &ArmState) {
        for (o, x) in self.parts_mut().into_iter().zip(other.parts()) {
            o.copy_from_slice(x);
        }
    }
}

/// Torques from outside the model, added to the joint equations (the disturbance hook).
pub trait ExternalTorques {
    /// Write the external torques at time `t_s` (s): `link_nm[i]` is added to the link-side
    /// equation of joint i (a torque on link i about its joint axis, tau_ext), `motor_nm[i]` to
    /// its motor side (tau_ext_m; plant-sim's motor disturbance ρm enters as −ρm). Both slices
    /// arrive zeroed. Called once per RK4 stage; must not allocate if the step is to stay
    /// allocation-free.
    fn torques_at(&mut self, t_s: f64, link_nm: &mut [f64], motor_nm: &mut [f64]);
}

/// No external torque.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoExternalTorques;

impl ExternalTorques for NoExternalTorques {
    fn torques_at(&mut self, _t_s: f64, _link_nm: &mut [f64], _motor_nm: &mut [f64]) {}
}

/// Any `FnMut(t_s, link_nm, motor_nm)` is an [`ExternalTorques`].
impl<F: FnMut(f64, &mut [f64], &mut [f64])> ExternalTorques for F {
    fn torques_at(&mut self, t_s: f64, link_nm: &mut [f64], motor_nm: &mut [f64]) {
        self(t_s, link_nm, motor_nm)
    }
}

/// The total energy of the flexible arm and its parts in J (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmEnergy {
    /// `½ q'ᵀ M(q) q'`.
    pub link_kinetic_j: f64,
    /// `U_g(q) = −Σ mᵢ gᵀ cᵢ` (zero at the base frame's origin).
    pub gravity_j: f64,
    /// `Σ ½ J_m,i theta_i'²`.
    pub motor_kinetic_j: f64,
    /// `Σ ½ K_i (theta_i/n_i − q_i)²`.
    pub spring_j: f64,
    /// `½ k pen²` of the contact plane's spring ([`crate::contact`]; 0 without a plane or out of
    /// contact).
    pub contact_j: f64,
}

impl ArmEnergy {
    /// The sum of the parts.
    pub fn total_j(&self) -> f64 {
        self.link_kinetic_j + self.gravity_j + self.motor_kinetic_j + self.spring_j + self.contact_j
    }
}

/// The flexible-joint arm: the rigid-body model, one [`FlexJointParams`] per joint, and every
/// buffer a derivative or an RK4 step needs.
#[derive(Debug, Clone)]
pub struct FlexibleArm {
    model: ArmModel,
    joints: Vec<FlexJointParams>,
    ws: ArmWorkspace,
    // Link-side generalised forces, then q'' (scratch of the derivative).
    link_nm: Vec<f64>,
    ext_link_nm: Vec<f64>,
    ext_motor_nm: Vec<f64>,
    k: [ArmState; 4],
    stage: ArmState,
    /// Motor brakes engaged: every motor shaft held still (theta' = 0, theta'' = 0), the links
    /// on their springs.
    brakes: bool,
    /// The plane the tip may touch, if any.
    contact: Option<ContactPlane>,
}

impl FlexibleArm {
    /// The arm of `model` with `joints[i]` on joint i. Checks the count and the ranges.
    pub fn new(model: ArmModel, joints: Vec<FlexJointParams>) -> Result<Self, FlexParamsError> {
        let n = model.dof();
        if joints.len() != n {
            return Err(FlexParamsError::JointCount { expected: n, got: joints.len() });
        }
        for (i, p) in joints.iter().enumerate() {
            let checks: [(&'static str, f64, bool); 5] = [
                ("gear_ratio", p.gear_ratio, false),
                ("stiffness_nm_per_rad", p.stiffness_nm_per_rad, false),
                ("motor_inertia_kgm2", p.motor_inertia_kgm2, false),
                ("motor_damping_nms_per_rad", p.motor_damping_nms_per_rad, true),
                ("link_damping_nms_per_rad", p.link_damping_nms_per_rad, true),
            ];
            for (key, value, zero_ok) in checks {
                let ok = value.is_finite() && if zero_ok { value >= 0.0 } else { value > 0.0 };
                if !ok {
                    return Err(FlexParamsError::OutOfRange {
                        joint: i,
                        name: model.joints()[i].name.clone(),
                        key,
                        value,
                        range: if zero_ok { ">= 0" } else { "> 0" },
                    });
                }
            }
        }
        let ws = model.workspace();
        Ok(FlexibleArm {
            joints,
            ws,
            link_nm: vec![0.0; n],
            ext_link_nm: vec![0.0; n],
            ext_motor_nm: vec![0.0; n],
            k: std::array::from_fn(|_| ArmState::zeros(n)),
            stage: ArmState::zeros(n),
            brakes: false,
            contact: None,
            model,
        })
    }

    /// Engage (true) or release the motor brakes. Engaged, every motor shaft is held where it
    /// is: the derivative has theta'' = 0 and theta' = 0 (the caller stops the shafts, e.g.
    /// [`ArmState::theta_dot_rad_per_s`] set to zero: a brake that clamps at once), the motor
    /// torques are ignored, and the links swing on the loaded springs, which keep carrying
    /// gravity. What a torque-controlled arm does when its controller falls silent.
    pub fn set_brakes(&mut self, engaged: bool) {
        self.brakes = engaged;
    }

    /// A plane the tip touches (None: free space). Its force enters the link side as
    /// `Jᵥ(q)ᵀ F` at every derivative, from that stage's q and q' ([`crate::contact`]).
    pub fn set_contact(&mut self, plane: Option<ContactPlane>) {
        self.contact = plane;
    }

    /// The contact plane, if any.
    pub fn contact(&self) -> Option<&ContactPlane> {
        self.contact.as_ref()
    }

    /// The force the plane applies to the tip in state `x` [N, base frame] (zero without a plane or
    /// out of contact), and the tip's position [m].
    pub fn contact_force(&mut self, x: &ArmState) -> (Vector3<f64>, Vector3<f64>) {
        let (tip, j) = self.model.tip_jacobian(&mut self.ws, &x.q_rad);
        let Some(plane) = &self.contact else { return (Vector3::zeros(), tip.pos) };
        let v = tip_velocity(j, &x.q_dot_rad_per_s);
        (plane.force_n(&tip.pos, &v), tip.pos)
    }

    /// Whether the motor brakes are engaged.
    pub fn brakes(&self) -> bool {
        self.brakes
    }

    /// The rigid-body model.
    pub fn model(&self) -> &ArmModel {
        &self.model
    }
    /// The joint parameters.
    pub fn joints(&self) -> &[FlexJointParams] {
        &self.joints
    }
    /// Number of joints N.
    pub fn dof(&self) -> usize {
        self.model.dof()
    }
    /// The rigid-body model with the workspace this arm owns, to evaluate M(q), g(q), ... of
    /// the arm without a second workspace (M(q) of the last derivative stage is in it).
    pub fn model_and_workspace(&mut self) -> (&ArmModel, &mut ArmWorkspace) {
        (&self.model, &mut self.ws)
    }

    /// Joint (spring) torques `tau_i = K_i (theta_i/n_i − q_i)` (Nm): what the torque sensors read.
    pub fn joint_torques(&self, x: &ArmState, tau_nm: &mut [f64]) {
        for (((t, p), q), th) in tau_nm.iter_mut().zip(&self.joints).zip(&x.q_rad).zip(&x.theta_rad) {
            *t = p.stiffness_nm_per_rad * (th / p.gear_ratio - q);
        }
    }

    /// The state derivative `dx = f(x, tau_m, tau_ext)` with the external torques already in
    /// `self.ext_*`.
    fn derivative_inner(&mut self, x: &ArmState, tau_m_nm: &[f64], dx: &mut ArmState) -> Result<(), DynamicsError> {
        let n = self.dof();
        assert_eq!(tau_m_nm.len(), n, "tau_m has {} entries, the arm has {n} joints", tau_m_nm.len());
        assert_eq!(x.len(), n, "the state has {} joints, the arm has {n}", x.len());
        for (i, p) in self.joints.iter().enumerate() {
            let tau = p.stiffness_nm_per_rad * (x.theta_rad[i] / p.gear_ratio - x.q_rad[i]);
            self.link_nm[i] = tau - p.link_damping_nms_per_rad * x.q_dot_rad_per_s[i] + self.ext_link_nm[i];
            dx.theta_dot_rad_per_s[i] = (tau_m_nm[i] + self.ext_motor_nm[i]
                - p.motor_damping_nms_per_rad * x.theta_dot_rad_per_s[i]
                - tau / p.gear_ratio)
                / p.motor_inertia_kgm2;
        }
        if let Some(plane) = &self.contact {
            let (tip, j) = self.model.tip_jacobian(&mut self.ws, &x.q_rad);
            let f = plane.force_n(&tip.pos, &tip_velocity(j, &x.q_dot_rad_per_s));
            if f != Vector3::zeros() {
                // The generalised force of a force at the tip's origin: Jv^T F.
                for (i, l) in self.link_nm.iter_mut().enumerate() {
                    *l += j[(0, i)] * f.x + j[(1, i)] * f.y + j[(2, i)] * f.z;
                }
            }
        }
        dx.q_rad.copy_from_slice(&x.q_dot_rad_per_s);
        dx.theta_rad.copy_from_slice(&x.theta_dot_rad_per_s);
        if self.brakes {
            dx.theta_rad.fill(0.0);
            dx.theta_dot_rad_per_s.fill(0.0);
        }
        self.model.forward_dynamics(&mut self.ws, &x.q_rad, &x.q_dot_rad_per_s, &self.link_nm, &mut dx.q_dot_rad_per_s)
    }

    /// The state derivative at time `t_s` for held motor torques `tau_m_nm` and the external
    /// torques of `ext` at `t_s`.
    pub fn derivative(
        &mut self,
        x: &ArmState,
        t_s: f64,
        tau_m_nm: &[f64],
        ext: &mut impl ExternalTorques,
        dx: &mut ArmState,
    ) -> Result<(), DynamicsError> {
        self.load_external(ext, t_s);
        self.derivative_inner(x, tau_m_nm, dx)
    }

    fn load_external(&mut self, ext: &mut impl ExternalTorques, t_s: f64) {
        self.ext_link_nm.fill(0.0);
        self.ext_motor_nm.fill(0.0);
        ext.torques_at(t_s, &mut self.ext_link_nm, &mut self.ext_motor_nm);
    }

    /// One RK4 step of `h_s` from `x` at time `t_s`, in place: motor torques `tau_m_nm` held over
    /// the step (zero-order hold), `ext` evaluated at t, t + h/2 (twice) and t + h. On an error
    /// (M(q) not positive definite at a stage: a diverged or non-finite state) `x` is unchanged.
    pub fn step(
        &mut self,
        x: &mut ArmState,
        t_s: f64,
        h_s: f64,
        tau_m_nm: &[f64],
        ext: &mut impl ExternalTorques,
    ) -> Result<(), DynamicsError> {
        // The stage buffers move out of self for the duration of the step (no allocation: arrays
        // of Vecs are swapped, not copied).
        let mut k = std::mem::take(&mut self.k);
        let mut stage = std::mem::take(&mut self.stage);
        let result = (|| {
            let [k1, k2, k3, k4] = &mut k;
            self.load_external(ext, t_s);
            self.derivative_inner(x, tau_m_nm, k1)?;
            stage.set_axpy(x, 0.5 * h_s, k1);
            self.load_external(ext, t_s + 0.5 * h_s);
            self.derivative_inner(&stage, tau_m_nm, k2)?;
            stage.set_axpy(x, 0.5 * h_s, k2);
            self.load_external(ext, t_s + 0.5 * h_s);
            self.derivative_inner(&stage, tau_m_nm, k3)?;
            stage.set_axpy(x, h_s, k3);
            self.load_external(ext, t_s + h_s);
            self.derivative_inner(&stage, tau_m_nm, k4)?;
            let w = h_s / 6.0;
            let ks = [k1.parts(), k2.parts(), k3.parts(), k4.parts()];
            for (c, xc) in x.parts_mut().into_iter().enumerate() {
                for (i, xi) in xc.iter_mut().enumerate() {
                    *xi += w * (ks[0][c][i] + 2.0 * ks[1][c][i] + 2.0 * ks[2][c][i] + ks[3][c][i]);
                }
            }
            Ok(())
        })();
        self.k = k;
        self.stage = stage;
        result
    }

    /// The energy of a state, by parts.
    pub fn energy(&mut self, x: &ArmState) -> ArmEnergy {
        let link_kinetic_j = self.model.kinetic_energy(&mut self.ws, &x.q_rad, &x.q_dot_rad_per_s);
        let gravity_j = self.model.potential_energy(&mut self.ws, &x.q_rad);
        let (mut motor_kinetic_j, mut spring_j) = (0.0, 0.0);
        for (i, p) in self.joints.iter().enumerate() {
            let w = x.theta_dot_rad_per_s[i];
            let d = x.theta_rad[i] / p.gear_ratio - x.q_rad[i];
            motor_kinetic_j += 0.5 * p.motor_inertia_kgm2 * w * w;
            spring_j += 0.5 * p.stiffness_nm_per_rad * d * d;
        }
        let contact_j = match &self.contact {
            Some(plane) => plane.energy_j(&self.model.tip_pose(&mut self.ws, &x.q_rad).pos),
            None => 0.0,
        };
        ArmEnergy { link_kinetic_j, gravity_j, motor_kinetic_j, spring_j, contact_j }
    }
}

/// The linear velocity of the tip's origin, the first three rows of `J q'` [m/s].
fn tip_velocity(j: &nalgebra::DMatrix<f64>, qd: &[f64]) -> Vector3<f64> {
    let mut v = Vector3::zeros();
    for (i, &w) in qd.iter().enumerate() {
        v += Vector3::new(j[(0, i)], j[(1, i)], j[(2, i)]) * w;
    }
    v
}
