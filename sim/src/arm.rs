//! `flexjoint simulate` for an arm (`[arm]` in the config, issue #18): the N-joint plant
//! (`flexjoint_arm::FlexibleArm` with a torque sensor and encoders on every joint) and the
//! per-joint PD (+ DOB) of `flexjoint_controller::arm` in lockstep, with the timing model of the
//! 1-DOF [`crate::simulate`]:
//!
//! 1. the sensors are read at t_k → one sample of N joints;
//! 2. the controller answers it → N motor torques (none in scenario `free`: zero torque);
//! 3. the plant integrates [t_k, t_k + T) with those torques held (zero-order hold), in RK4 steps of
//!    `plant.integration_step_s`, checking its safety limits after every step.
//!
//! One row per control sample, taken before the plant advances.
//!
//! **Set-up** ([`load_arm`]) is where the checks that need the URDF are made: the file can be read
//! and is a serial chain (`arm.urdf`, `arm.tip_link`), and it has as many revolute joints as the
//! config has `[[arm.joint]]` tables (`arm.joint`). Each failure is an [`ArmSetupError`] naming the
//! key (the binary exits 2 on it, as on a bad config).
//!
//! **Initial state.** `free`: at rest at `scenario.initial_link_angles_rad` with unloaded springs,
//! theta_i = n_i q_i. `gravity-comp`: at rest at the same angles in static equilibrium, the springs
//! carrying gravity (tau = g(q0), theta_i = n_i (q0_i + g_i(q0)/K_i)), as if the arm had been held
//! there by its motors; the controller's DOBs start at the matching steady state.
//!
//! **Disturbance.** `[disturbance]` (the 1-DOF table) does not apply; each `[[arm.joint]]` may
//! have a load torque on its motor shaft, `rho_m,i(t) = disturbance_offset_nm +
//! disturbance_amplitude_nm sin(disturbance_frequency_rad_per_s t)` (placement `motor`), none in
//! `free`.
//!
//! **Limits.** Per joint, the 1-DOF `[plant]` limits: commands clamped to ±`motor_torque_limit_nm`
//! (lowered to the URDF's effort / n where it gives one and the URDF limits are enforced),
//! a safety stop (zero torque, the run ends) beyond |q_i| > `link_angle_limit_rad` or
//! |q_i'| > `link_velocity_limit_rad_per_s` or on a non-finite state; with
//! `arm.enforce_urdf_limits`, the URDF's position and velocity limits too (a safety stop).
//!
//! **The coupling torque**, recorded per joint: from the plant's truth at each sample,
//! `c_i = (M(q) q'')_i − M_ii(q) q''_i + (C(q, q') q')_i` — the link-side torque on joint i from the
//! motion of the other links (inertial coupling) and the velocity products, with q'' the plant's
//! own acceleration under the command just computed. It is what joint i's torque loop must reject
//! beyond its own link's inertia and gravity.

use flexjoint_arm::{
    ArmModel, ArmState, Chain, DynamicsError, FlexJointParams, FlexParamsError, FlexibleArm, LoadError,
};
use flexjoint_common::config::{ArmScenario, Config, ControlMode};
use flexjoint_common::metrics::{WINDOW_START_S, WINDOW_TOLERANCE_S};
use flexjoint_controller::{ArmController, ArmInput};
use flexjoint_plant_sim::{JointSensors, SensorReading};
use serde::Serialize;

/// A check against the URDF failed. Each variant names the config key it is about ([`Self::key`]).
#[derive(Debug, thiserror::Error)]
pub enum ArmSetupError {
    /// The config has no `[arm]` table.
    #[error("the config has no [arm] table")]
    NoArm,
    /// The URDF cannot be read or is not a usable serial chain.
    #[error("invalid value for `{key}`: cannot load the arm from {path}: {source}")]
    Urdf {
        /// `arm.urdf`, or `arm.tip_link` for an unknown tip.
        key: &'static str,
        /// The URDF file.
        path: String,
        /// What is wrong with it.
        source: LoadError,
    },
    /// The URDF's chain has another number of revolute joints than there are `[[arm.joint]]`.
    #[error(
        "invalid value for `arm.joint`: {configured} [[arm.joint]] tables, but {path} has {dof} revolute joints on its chain ({names})"
    )]
    JointCount {
        /// The URDF file.
        path: String,
        /// Its joints on the chain.
        dof: usize,
        /// `[[arm.joint]]` tables.
        configured: usize,
        /// The URDF joints' names, in chain order.
        names: String,
    },
    /// An initial link angle outside its joint's URDF position limits.
    #[error(
        "invalid value for `scenario.initial_link_angles_rad`: joint {joint} ({name}) at {q_rad} rad is outside its URDF limits [{lower_rad}, {upper_rad}] rad"
    )]
    InitialAngle {
        /// Joint, 1 ..= N.
        joint: usize,
        /// The URDF joint's name.
        name: String,
        /// The configured angle [rad].
        q_rad: f64,
        /// Lower limit [rad].
        lower_rad: f64,
        /// Upper limit [rad].
        upper_rad: f64,
    },
    /// A joint parameter the arm refuses (validation normally catches it first).
    #[error("invalid value for `arm.joint[{joint}]`: {source}", joint = joint_of(.0), source = .0)]
    Params(FlexParamsError),
}

fn joint_of(e: &FlexParamsError) -> usize {
    match e {
        FlexParamsError::OutOfRange { joint, .. } => joint + 1,
        FlexParamsError::JointCount { .. } => 0,
    }
}

impl ArmSetupError {
    /// The config key the error is about, e.g. `arm.urdf`.
    pub fn key(&self) -> String {
        match self {
            ArmSetupError::NoArm => "arm".to_owned(),
            ArmSetupError::Urdf { key, .. } => (*key).to_owned(),
            ArmSetupError::JointCount { .. } => "arm.joint".to_owned(),
            ArmSetupError::InitialAngle { .. } => "scenario.initial_link_angles_rad".to_owned(),
            ArmSetupError::Params(FlexParamsError::OutOfRange { joint, key, .. }) => {
                format!("arm.joint[{}].{key}", joint + 1)
            }
            ArmSetupError::Params(FlexParamsError::JointCount { .. }) => "arm.joint".to_owned(),
        }
    }
}

/// The arm of a config: its rigid-body model (gravity `arm.gravity_m_per_s2`) and the joint
/// parameters of every `[[arm.joint]]`, checked against each other.
pub fn load_arm(cfg: &Config) -> Result<(ArmModel, Vec<FlexJointParams>), ArmSetupError> {
    let arm = cfg.arm.as_ref().ok_or(ArmSetupError::NoArm)?;
    let chain = if arm.tip_link.is_empty() { Chain::Auto } else { Chain::ToTip(arm.tip_link.clone()) };
    let model = ArmModel::from_urdf_file(&arm.urdf, &chain).map_err(|source| ArmSetupError::Urdf {
        key: if matches!(source, LoadError::UnknownTip { .. }) { "arm.tip_link" } else { "arm.urdf" },
        path: arm.urdf.clone(),
        source,
    })?;
    let model = model.with_gravity_magnitude(arm.gravity_m_per_s2);
    if model.dof() != arm.joints.len() {
        return Err(ArmSetupError::JointCount {
            path: arm.urdf.clone(),
            dof: model.dof(),
            configured: arm.joints.len(),
            names: model.joints().iter().map(|j| j.name.as_str()).collect::<Vec<_>>().join(", "),
        });
    }
    let joints = arm
        .joints
        .iter()
        .map(|j| FlexJointParams {
            gear_ratio: j.gear_ratio,
            stiffness_nm_per_rad: j.stiffness_nm_per_rad,
            motor_inertia_kgm2: j.motor_inertia_kgm2,
            motor_damping_nms_per_rad: j.motor_damping_nms_per_rad,
            link_damping_nms_per_rad: j.link_damping_nms_per_rad,
        })
        .collect();
    Ok((model, joints))
}

/// Why the arm's plant stopped itself (the run ends there).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ArmSafetyStop {
    /// |q_i| beyond `plant.link_angle_limit_rad`: (0-based joint, q [rad]).
    LinkAngle(usize, f64),
    /// |q_i'| beyond `plant.link_velocity_limit_rad_per_s`: (0-based joint, q' [rad/s]).
    LinkVelocity(usize, f64),
    /// q_i outside the URDF joint's `<limit lower upper>`: (0-based joint, q [rad]).
    JointLimit(usize, f64),
    /// |q_i'| beyond the URDF joint's `<limit velocity>` (when given): (0-based joint, q' [rad/s]).
    JointVelocityLimit(usize, f64),
    /// The state became non-finite (or M(q) lost positive definiteness).
    NonFinite,
}

impl std::fmt::Display for ArmSafetyStop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ArmSafetyStop::LinkAngle(i, q) => write!(f, "joint {} link angle {q:.3} rad beyond its limit", i + 1),
            ArmSafetyStop::LinkVelocity(i, v) => {
                write!(f, "joint {} link velocity {v:.3} rad/s beyond its limit", i + 1)
            }
            ArmSafetyStop::JointLimit(i, q) => {
                write!(f, "joint {} link angle {q:.3} rad outside its URDF position limits", i + 1)
            }
            ArmSafetyStop::JointVelocityLimit(i, v) => {
                write!(f, "joint {} link velocity {v:.3} rad/s beyond its URDF velocity limit", i + 1)
            }
            ArmSafetyStop::NonFinite => write!(f, "state became non-finite"),
        }
    }
}

/// A motor-side load torque rho_m(t) = offset + amplitude sin(omega t) on one joint [Nm].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct MotorLoad {
    offset: f64,
    amplitude: f64,
    omega: f64,
}

/// What an arm's sensors read at one instant, per joint (see [`ArmPlant::read_sensors`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ArmReading {
    /// Torque sensors [Nm].
    pub tau_nm: Vec<f64>,
    /// Motor encoder angles theta_i [rad] (motor shaft).
    pub motor_angle_rad: Vec<f64>,
    /// Motor velocities [rad/s].
    pub motor_velocity_rad_s: Vec<f64>,
    /// Link encoder angles q_i [rad].
    pub link_angle_rad: Vec<f64>,
    /// Link velocities [rad/s].
    pub link_velocity_rad_s: Vec<f64>,
}

impl ArmReading {
    /// Zeros for `n` joints (allocated once; [`ArmPlant::read_sensors`] fills it in place).
    pub fn zeros(n: usize) -> Self {
        let z = vec![0.0; n];
        Self {
            tau_nm: z.clone(),
            motor_angle_rad: z.clone(),
            motor_velocity_rad_s: z.clone(),
            link_angle_rad: z.clone(),
            link_velocity_rad_s: z,
        }
    }
}

/// The simulated arm: the flexible arm, its state and time, the applied torques, limits and the
/// per-joint motor loads. Allocation-free after construction.
#[derive(Debug, Clone)]
pub struct ArmPlant {
    arm: FlexibleArm,
    x: ArmState,
    t_s: f64,
    h_s: f64,
    tau_m_applied: Vec<f64>,
    loads: Vec<MotorLoad>,
    /// Per joint: `plant.motor_torque_limit_nm`, or the URDF's effort reflected to the motor,
    /// effort / n, if lower and enforced (`flexjoint_controller::arm::motor_torque_limits_nm`).
    torque_limits_nm: Vec<f64>,
    angle_limit_rad: f64,
    velocity_limit_rad_s: f64,
    /// The URDF's position limits [rad] (±∞ for a continuous joint) and velocity limits [rad/s]
    /// (∞ where the URDF gives none), per joint.
    urdf_limits: Vec<(f64, f64, f64)>,
    stop: Option<ArmSafetyStop>,
    /// Each joint's torque sensor and encoders (`[plant]`'s noise and resolution, a noise stream
    /// per joint).
    sensors: Vec<JointSensors>,
    // Scratch for the coupling torque.
    dx: ArmState,
    c_nm: Vec<f64>,
}

impl ArmPlant {
    /// The plant of `cfg`'s arm (model and joints from [`load_arm`]) in the scenario's initial state.
    pub fn new(cfg: &Config, model: ArmModel, joints: Vec<FlexJointParams>) -> Result<Self, ArmSetupError> {
        let arm_cfg = cfg.arm.as_ref().ok_or(ArmSetupError::NoArm)?;
        let n = joints.len();
        let enforce = arm_cfg.enforce_urdf_limits;
        let urdf_limits: Vec<(f64, f64, f64)> = model
            .joints()
            .iter()
            .map(|j| {
                let v = j.limits.velocity_rad_per_s;
                if enforce {
                    (j.limits.lower_rad, j.limits.upper_rad, if v > 0.0 { v } else { f64::INFINITY })
                } else {
                    (f64::NEG_INFINITY, f64::INFINITY, f64::INFINITY)
                }
            })
            .collect();
        let q0 = cfg.arm_nominal_pose_rad();
        for (i, (j, &q)) in model.joints().iter().zip(&q0).enumerate() {
            if enforce && !j.limits.contains(q) {
                return Err(ArmSetupError::InitialAngle {
                    joint: i + 1,
                    name: j.name.clone(),
                    q_rad: q,
                    lower_rad: j.limits.lower_rad,
                    upper_rad: j.limits.upper_rad,
                });
            }
        }
        let torque_limits_nm =
            flexjoint_controller::arm::motor_torque_limits_nm(cfg, cfg.plant.motor_torque_limit_nm, &model);
        let mut arm = FlexibleArm::new(model, joints).map_err(ArmSetupError::Params)?;
        let mut x = ArmState::at_rest_unloaded(&q0, arm.joints());
        let free = cfg.scenario.arm_scenario == ArmScenario::Free;
        // Held at rest until the first command: the springs carry gravity, and the motors the
        // springs (tau_m,i = g_i / n_i: static equilibrium of the motor side). `simulate` applies
        // its first command before it integrates; a real-time plant integrates the loop delay
        // before the first command arrives, which with zero torque would kick every motor.
        let mut tau_m_applied = vec![0.0; n];
        if !free {
            let mut g = vec![0.0; n];
            let (model, ws) = arm.model_and_workspace();
            model.gravity_torques(ws, &q0, &mut g);
            for (i, p) in arm.joints().iter().enumerate() {
                x.theta_rad[i] = p.gear_ratio * (q0[i] + g[i] / p.stiffness_nm_per_rad);
                tau_m_applied[i] = (g[i] / p.gear_ratio).clamp(-torque_limits_nm[i], torque_limits_nm[i]);
            }
        }
        let loads = arm_cfg
            .joints
            .iter()
            .map(|j| {
                if free {
                    MotorLoad::default()
                } else {
                    MotorLoad {
                        offset: j.disturbance_offset_nm,
                        amplitude: j.disturbance_amplitude_nm,
                        omega: j.disturbance_frequency_rad_per_s,
                    }
                }
            })
            .collect();
        Ok(Self {
            arm,
            x,
            t_s: 0.0,
            h_s: cfg.plant.integration_step_s,
            tau_m_applied,
            loads,
            torque_limits_nm,
            angle_limit_rad: cfg.plant.link_angle_limit_rad,
            velocity_limit_rad_s: cfg.plant.link_velocity_limit_rad_per_s,
            urdf_limits,
            stop: None,
            sensors: (0..n).map(|i| JointSensors::for_joint(&cfg.plant, i)).collect(),
            dx: ArmState::zeros(n),
            c_nm: vec![0.0; n],
        })
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.arm.dof()
    }
    /// The state now.
    pub fn state(&self) -> &ArmState {
        &self.x
    }
    /// Plant time [s].
    pub fn time_s(&self) -> f64 {
        self.t_s
    }
    /// The flexible arm (truth).
    pub fn arm(&mut self) -> &mut FlexibleArm {
        &mut self.arm
    }
    /// The safety stop, if one happened.
    pub fn safety_stop(&self) -> Option<ArmSafetyStop> {
        self.stop
    }
    /// The total energy now (links, motors, springs, gravity) [J].
    pub fn energy_j(&mut self) -> f64 {
        self.arm.energy(&self.x).total_j()
    }
    /// The torques applied now [Nm].
    pub fn applied_torques(&self) -> &[f64] {
        &self.tau_m_applied
    }

    /// The motor-side load torques rho_m,i(t) acting now (the joints' disturbances), into `out` [Nm].
    pub fn motor_loads(&self, out: &mut [f64]) {
        for (o, l) in out.iter_mut().zip(&self.loads) {
            *o = l.offset + l.amplitude * (l.omega * self.t_s).sin();
        }
    }

    /// Engage the motor brakes (the command watchdog's safe state): the motors stop at once and
    /// are held, their torque zero; the links stay on the loaded springs, which carry gravity, so
    /// the arm does not fall (with zero torque it would). Released by the next [`Self::apply`].
    pub fn engage_brakes(&mut self) {
        self.tau_m_applied.fill(0.0);
        self.x.theta_dot_rad_per_s.fill(0.0);
        self.arm.set_brakes(true);
    }

    /// Whether the motor brakes are engaged.
    pub fn brakes_engaged(&self) -> bool {
        self.arm.brakes()
    }

    /// The true joint torques now: tau_i = K_i (theta_i/n_i − q_i) [Nm].
    pub fn read_torques(&self, tau_nm: &mut [f64]) {
        self.arm.joint_torques(&self.x, tau_nm);
    }

    /// What the sensors read now, into `out`: each joint's torque sensor (the true torque plus
    /// `plant.torque_noise_std_nm` of Gaussian noise) and its encoders (both angles quantised to
    /// `plant.encoder_counts_per_rev`; the velocities as they are), as the one-joint plant's
    /// sensors. Each call draws the next noise sample: call it once per sensor sample.
    /// Allocation-free.
    pub fn read_sensors(&mut self, out: &mut ArmReading) {
        self.arm.joint_torques(&self.x, &mut out.tau_nm);
        for (i, s) in self.sensors.iter_mut().enumerate() {
            let r = s.read_values(&SensorReading {
                tau_nm: out.tau_nm[i],
                motor_angle_rad: self.x.theta_rad[i],
                motor_velocity_rad_s: self.x.theta_dot_rad_per_s[i],
                link_angle_rad: self.x.q_rad[i],
                link_velocity_rad_s: self.x.q_dot_rad_per_s[i],
            });
            out.tau_nm[i] = r.tau_nm;
            out.motor_angle_rad[i] = r.motor_angle_rad;
            out.motor_velocity_rad_s[i] = r.motor_velocity_rad_s;
            out.link_angle_rad[i] = r.link_angle_rad;
            out.link_velocity_rad_s[i] = r.link_velocity_rad_s;
        }
    }

    /// Apply motor torques from now on, each clamped to the actuator limit; a non-finite entry
    /// keeps that joint's previous torque. After a safety stop the torques stay zero.
    pub fn apply(&mut self, tau_m_nm: &[f64]) {
        if self.stop.is_some() {
            return;
        }
        self.arm.set_brakes(false);
        for ((a, &t), &limit) in self.tau_m_applied.iter_mut().zip(tau_m_nm).zip(&self.torque_limits_nm) {
            if t.is_finite() {
                *a = t.clamp(-limit, limit);
            }
        }
    }

    /// The coupling torques now under the applied torques (module doc), into `out` [Nm].
    pub fn coupling_torques(&mut self, out: &mut [f64]) -> Result<(), DynamicsError> {
        let loads = &self.loads;
        let mut ext = |t: f64, _link: &mut [f64], motor: &mut [f64]| {
            for (m, l) in motor.iter_mut().zip(loads) {
                *m = -(l.offset + l.amplitude * (l.omega * t).sin());
            }
        };
        self.arm.derivative(&self.x, self.t_s, &self.tau_m_applied, &mut ext, &mut self.dx)?;
        let (model, ws) = self.arm.model_and_workspace();
        // M(q) of this derivative is still in the workspace.
        let m = ws.last_mass_matrix();
        let n = out.len();
        for i in 0..n {
            let mut s = 0.0;
            for k in 0..n {
                if k != i {
                    s += m[(i, k)] * self.dx.q_dot_rad_per_s[k];
                }
            }
            out[i] = s;
        }
        model.coriolis_torques(ws, &self.x.q_rad, &self.x.q_dot_rad_per_s, &mut self.c_nm);
        for (o, c) in out.iter_mut().zip(&self.c_nm) {
            *o += c;
        }
        Ok(())
    }

    /// Integrate `dt_s` with the applied torques held: whole RK4 steps of h, then a shorter one
    /// for a remainder (as `PlantSim::advance`), the limits checked after each step.
    pub fn advance(&mut self, dt_s: f64) {
        let eps = 1e-9 * self.h_s;
        let mut left = dt_s;
        while left > eps && self.stop.is_none() {
            let h = if left >= self.h_s - eps { self.h_s } else { left };
            let loads = &self.loads;
            let mut ext = |t: f64, _link: &mut [f64], motor: &mut [f64]| {
                for (m, l) in motor.iter_mut().zip(loads) {
                    *m = -(l.offset + l.amplitude * (l.omega * t).sin());
                }
            };
            if self.arm.step(&mut self.x, self.t_s, h, &self.tau_m_applied, &mut ext).is_err() {
                self.stop = Some(ArmSafetyStop::NonFinite);
            } else {
                self.t_s += h;
                left -= h;
                self.check_limits();
            }
            if self.stop.is_some() {
                self.tau_m_applied.fill(0.0);
            }
        }
    }

    fn check_limits(&mut self) {
        if !self.x.is_finite() {
            self.stop = Some(ArmSafetyStop::NonFinite);
            return;
        }
        for (i, (&q, &v)) in self.x.q_rad.iter().zip(&self.x.q_dot_rad_per_s).enumerate() {
            if q.abs() > self.angle_limit_rad {
                self.stop = Some(ArmSafetyStop::LinkAngle(i, q));
                return;
            }
            if v.abs() > self.velocity_limit_rad_s {
                self.stop = Some(ArmSafetyStop::LinkVelocity(i, v));
                return;
            }
            let (lower, upper, v_max) = self.urdf_limits[i];
            if !(lower..=upper).contains(&q) {
                self.stop = Some(ArmSafetyStop::JointLimit(i, q));
                return;
            }
            if v.abs() > v_max {
                self.stop = Some(ArmSafetyStop::JointVelocityLimit(i, v));
                return;
            }
        }
    }
}

/// The traces of an arm run: one entry per control sample and joint, row-major
/// (`q_rad[k * n + i]` is joint i at sample k).
#[derive(Debug, Clone, Default)]
pub struct ArmTrace {
    /// Joints N.
    pub n: usize,
    /// Sample times [s].
    pub t_s: Vec<f64>,
    /// Link angles q [rad].
    pub q_rad: Vec<f64>,
    /// Link velocities q' [rad/s].
    pub dq_rad_s: Vec<f64>,
    /// Motor angles theta (motor side) [rad].
    pub theta_rad: Vec<f64>,
    /// Motor velocities theta' [rad/s].
    pub dtheta_rad_s: Vec<f64>,
    /// Measured joint torques [Nm].
    pub tau_nm: Vec<f64>,
    /// Motor torque commands [Nm] (0 in `free`).
    pub tau_m_nm: Vec<f64>,
    /// Desired joint torques [Nm] (0 in `free`).
    pub tau_d_nm: Vec<f64>,
    /// DOB estimates [Nm] (0 in `pd` and `free`).
    pub d_hat_nm: Vec<f64>,
    /// Coupling torques from the other links' motion (module doc) [Nm].
    pub coupling_nm: Vec<f64>,
    /// Total energy of the arm (links, motors, springs, gravity) [J].
    pub energy_j: Vec<f64>,
}

impl ArmTrace {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }
    /// No samples.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }
    /// Joint i's entries of one trace, over the samples.
    pub fn joint<'a>(&self, trace: &'a [f64], i: usize) -> impl Iterator<Item = f64> + 'a {
        let n = self.n;
        trace.iter().skip(i).step_by(n).copied()
    }
    /// The CSV header: `t_s` and, for i = 1..N, `q{i}_rad, dq{i}_rad_s, theta{i}_rad,
    /// dtheta{i}_rad_s, tau{i}_nm, tau_m{i}_nm`.
    pub fn csv_header(&self) -> Vec<String> {
        let mut h = vec!["t_s".to_owned()];
        for i in 1..=self.n {
            for name in ["q{}_rad", "dq{}_rad_s", "theta{}_rad", "dtheta{}_rad_s", "tau{}_nm", "tau_m{}_nm"] {
                h.push(name.replace("{}", &i.to_string()));
            }
        }
        h
    }
    /// Row k of the CSV, in the order of [`Self::csv_header`].
    pub fn csv_row(&self, k: usize) -> Vec<f64> {
        let mut r = Vec::with_capacity(1 + 6 * self.n);
        r.push(self.t_s[k]);
        for i in 0..self.n {
            let j = k * self.n + i;
            r.extend([
                self.q_rad[j],
                self.dq_rad_s[j],
                self.theta_rad[j],
                self.dtheta_rad_s[j],
                self.tau_nm[j],
                self.tau_m_nm[j],
            ]);
        }
        r
    }
}

/// One joint's metrics over the metrics window (0.5 s ≤ t < end, as the 1-DOF metrics).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ArmJointMetrics {
    /// Joint, 1 ..= N.
    pub joint: usize,
    /// RMS of e = tau_d − tau [Nm].
    pub rms_e: f64,
    /// max |e| [Nm].
    pub max_abs_e: f64,
    /// RMS of the coupling torque [Nm].
    pub rms_coupling: f64,
    /// max |coupling torque| [Nm].
    pub max_abs_coupling: f64,
    /// RMS of tau_m [Nm].
    pub rms_tau_m: f64,
    /// max |tau_m| [Nm].
    pub max_abs_tau_m: f64,
    /// max |q'| [rad/s].
    pub max_abs_dq: f64,
}

/// The result of an arm run.
#[derive(Debug, Clone)]
pub struct ArmSimResult {
    /// Scenario.
    pub scenario: ArmScenario,
    /// Control law (meaningless in `free`).
    pub mode: ControlMode,
    /// The URDF joints' names, chain order.
    pub joint_names: Vec<String>,
    /// The nominal link inertias the DOBs use [kg m^2] (empty in `free`).
    pub nominal_link_inertias_kgm2: Vec<f64>,
    /// The traces.
    pub trace: ArmTrace,
    /// Per-joint metrics.
    pub metrics: Vec<ArmJointMetrics>,
    /// Why the plant stopped itself, if it did.
    pub safety_stop: Option<String>,
}

/// Run the arm scenario of `cfg` to its end (or to a safety stop).
pub fn simulate_arm(cfg: &Config) -> Result<ArmSimResult, ArmSetupError> {
    let (model, joints) = load_arm(cfg)?;
    let free = cfg.scenario.arm_scenario == ArmScenario::Free;
    let mut controller = if free { None } else { Some(ArmController::new(cfg, model.clone())) };
    let joint_names: Vec<String> = model.joints().iter().map(|j| j.name.clone()).collect();
    let mut plant = ArmPlant::new(cfg, model, joints)?;
    let n = plant.dof();
    let period = cfg.timing.period_s;
    let cycles = cfg.cycles() as usize;
    let mut tr = ArmTrace { n, ..Default::default() };
    for v in [
        &mut tr.q_rad,
        &mut tr.dq_rad_s,
        &mut tr.theta_rad,
        &mut tr.dtheta_rad_s,
        &mut tr.tau_nm,
        &mut tr.tau_m_nm,
        &mut tr.tau_d_nm,
        &mut tr.d_hat_nm,
        &mut tr.coupling_nm,
    ] {
        v.reserve(cycles * n);
    }
    let (mut sensed, mut tau_m, mut coupling) = (ArmReading::zeros(n), vec![0.0; n], vec![0.0; n]);
    let mut safety_stop = None;
    for _ in 0..cycles {
        let t = plant.time_s();
        plant.read_sensors(&mut sensed);
        if let Some(c) = controller.as_mut() {
            let out = c.step(&ArmInput {
                t_s: t,
                tau_nm: &sensed.tau_nm,
                link_angle_rad: &sensed.link_angle_rad,
                link_velocity_rad_s: &sensed.link_velocity_rad_s,
                motor_velocity_rad_s: &sensed.motor_velocity_rad_s,
            });
            for (i, o) in out.iter().enumerate() {
                tau_m[i] = o.tau_m;
                tr.tau_d_nm.push(o.tau_d);
                tr.d_hat_nm.push(o.d_hat);
            }
            // As the controller process does once its command is out.
            c.prepare_next();
        } else {
            tr.tau_d_nm.extend(std::iter::repeat_n(0.0, n));
            tr.d_hat_nm.extend(std::iter::repeat_n(0.0, n));
        }
        plant.apply(&tau_m);
        if plant.coupling_torques(&mut coupling).is_err() {
            coupling.fill(f64::NAN);
        }
        let x = plant.state();
        tr.t_s.push(t);
        tr.q_rad.extend_from_slice(&x.q_rad);
        tr.dq_rad_s.extend_from_slice(&x.q_dot_rad_per_s);
        tr.theta_rad.extend_from_slice(&x.theta_rad);
        tr.dtheta_rad_s.extend_from_slice(&x.theta_dot_rad_per_s);
        tr.tau_nm.extend_from_slice(&sensed.tau_nm);
        tr.tau_m_nm.extend_from_slice(&tau_m);
        tr.coupling_nm.extend_from_slice(&coupling);
        tr.energy_j.push(plant.energy_j());
        plant.advance(period);
        if let Some(stop) = plant.safety_stop() {
            safety_stop = Some(format!("safety stop at t = {:.3} s: {stop}", plant.time_s()));
            break;
        }
    }
    let metrics = arm_metrics(&tr);
    Ok(ArmSimResult {
        scenario: cfg.scenario.arm_scenario,
        mode: cfg.controller.mode,
        joint_names,
        nominal_link_inertias_kgm2: controller.map_or(Vec::new(), |c| c.nominal_link_inertias_kgm2().to_vec()),
        trace: tr,
        metrics,
        safety_stop,
    })
}

/// Per-joint metrics of a trace over 0.5 s ≤ t < end.
pub fn arm_metrics(tr: &ArmTrace) -> Vec<ArmJointMetrics> {
    arm_metrics_from(tr, WINDOW_START_S)
}

/// Per-joint metrics of a trace over `t0_s` ≤ t < end (a sample within 1 ns before `t0_s` counts).
pub fn arm_metrics_from(tr: &ArmTrace, t0_s: f64) -> Vec<ArmJointMetrics> {
    let n = tr.n;
    let first = tr.t_s.iter().position(|&t| t >= t0_s - WINDOW_TOLERANCE_S).unwrap_or(tr.len());
    let samples = (tr.len() - first) as f64;
    (0..n)
        .map(|i| {
            let mut m = ArmJointMetrics { joint: i + 1, ..Default::default() };
            let (mut se, mut sc, mut st) = (0.0, 0.0, 0.0);
            for k in first..tr.len() {
                let j = k * n + i;
                let e = tr.tau_d_nm[j] - tr.tau_nm[j];
                se += e * e;
                m.max_abs_e = m.max_abs_e.max(e.abs());
                let c = tr.coupling_nm[j];
                sc += c * c;
                m.max_abs_coupling = m.max_abs_coupling.max(c.abs());
                let tm = tr.tau_m_nm[j];
                st += tm * tm;
                m.max_abs_tau_m = m.max_abs_tau_m.max(tm.abs());
                m.max_abs_dq = m.max_abs_dq.max(tr.dq_rad_s[j].abs());
            }
            if samples > 0.0 {
                m.rms_e = (se / samples).sqrt();
                m.rms_coupling = (sc / samples).sqrt();
                m.rms_tau_m = (st / samples).sqrt();
            }
            m
        })
        .collect()
}

/// One joint's response to the torque step, measured as the difference of two runs that differ
/// only by the step (same config, same initial state): `Δx(t) = x_with(t) − x_without(t)` over
/// `t_step ≤ t < t_end`. What the arm does without the step (a slow sag when the torque loop has a
/// static error, the start transient) cancels, so Δe is the step's own effect on the joint's
/// tracking error and Δc the coupling torque the step put on it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StepResponse {
    /// Joint, 1 ..= N.
    pub joint: usize,
    /// RMS of Δe = Δ(tau_d − tau) [Nm].
    pub rms_de: f64,
    /// max |Δe| [Nm].
    pub max_abs_de: f64,
    /// RMS of the coupling torque's change Δc [Nm].
    pub rms_dcoupling: f64,
    /// max |Δc| [Nm].
    pub max_abs_dcoupling: f64,
    /// RMS of e itself in the run with the step [Nm].
    pub rms_e: f64,
}

/// Every joint's [`StepResponse`] from a run `with` the step and one `without` it.
pub fn step_response(with: &ArmTrace, without: &ArmTrace, t_step_s: f64, t_end_s: f64) -> Vec<StepResponse> {
    let n = with.n;
    assert_eq!(without.n, n, "two runs of the same arm");
    let first = with.t_s.iter().position(|&t| t >= t_step_s - WINDOW_TOLERANCE_S).unwrap_or(with.len());
    let end = with.t_s.iter().position(|&t| t >= t_end_s - WINDOW_TOLERANCE_S).unwrap_or(with.len()).min(without.len());
    (0..n)
        .map(|i| {
            let e = |tr: &ArmTrace, k: usize| tr.tau_d_nm[k * n + i] - tr.tau_nm[k * n + i];
            let mut r = StepResponse { joint: i + 1, ..Default::default() };
            let (mut se, mut sde, mut sdc) = (0.0, 0.0, 0.0);
            for k in first..end {
                let de = e(with, k) - e(without, k);
                let dc = with.coupling_nm[k * n + i] - without.coupling_nm[k * n + i];
                se += e(with, k) * e(with, k);
                sde += de * de;
                sdc += dc * dc;
                r.max_abs_de = r.max_abs_de.max(de.abs());
                r.max_abs_dcoupling = r.max_abs_dcoupling.max(dc.abs());
            }
            let m = end.saturating_sub(first).max(1) as f64;
            r.rms_e = (se / m).sqrt();
            r.rms_de = (sde / m).sqrt();
            r.rms_dcoupling = (sdc / m).sqrt();
            r
        })
        .collect()
}
