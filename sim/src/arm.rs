//! The simulated arm of an `[arm]` config (issue #18): the N-joint plant model
//! (`flexjoint_arm::FlexibleArm` with a torque sensor and encoders on every joint) that the plant
//! process and `flexjoint simulate` step through `flexjoint_plant_sim::Plant`, as they step the
//! paper's joint; and the torque-step study's difference of two runs ([`step_response`]).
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

//!
//! **The input-equivalent disturbance**, recorded per joint (`PlantTruth::disturbance_equiv_nm`):
//! what joint i's DOB estimates (docs/ARM.md §8),
//! `d_i = −ρm,i − B_m,i θ'_i + n_i J_m,i [(g_i + c_i + B_l,i q'_i)/M_ii(q) + τ_i (1/J_n,i − 1/M_ii(q))]`,
//! with J_n,i the controller's nominal link inertia (`flexjoint_controller::arm`).

use crate::Trace;
use crate::setup::SetupError;
use flexjoint_arm::{ArmModel, ArmState, ContactPlane, DynamicsError, FlexJointParams, FlexibleArm};
use flexjoint_common::config::{ArmScenario, Config};
use flexjoint_common::metrics::WINDOW_TOLERANCE_S;
use flexjoint_common::samples::{JointSensorSample, PlantTruth};
use flexjoint_plant_sim::{JointSensors, PlantModel, SafetyStop, SensorReading};
use serde::Serialize;

/// A motor-side load torque rho_m(t) = offset + amplitude sin(omega t) on one joint [Nm].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct MotorLoad {
    offset: f64,
    amplitude: f64,
    omega: f64,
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
    stop: Option<SafetyStop>,
    /// Each joint's torque sensor and encoders (`[plant]`'s noise and resolution, a noise stream
    /// per joint).
    sensors: Vec<JointSensors>,
    /// The controller's nominal link inertias J_n,i (the input-equivalent disturbance's reference).
    nominal_link_inertia_kgm2: Vec<f64>,
    // Scratch for the truth's torques.
    dx: ArmState,
    c_nm: Vec<f64>,
    g_nm: Vec<f64>,
    m_ii: Vec<f64>,
}

impl ArmPlant {
    /// The plant of `cfg`'s arm (model and joints from [`load_arm`](crate::setup::load_arm)) in the
    /// scenario's initial state.
    pub fn new(cfg: &Config, model: ArmModel, joints: Vec<FlexJointParams>) -> Result<Self, SetupError> {
        let arm_cfg = cfg.arm.as_ref().ok_or(SetupError::NoArm)?;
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
        let q0 = cfg.nominal_pose_rad();
        for (i, (j, &q)) in model.joints().iter().zip(&q0).enumerate() {
            if enforce && !j.limits.contains(q) {
                return Err(SetupError::InitialAngle {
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
        let nominal_link_inertia_kgm2 = flexjoint_controller::arm::nominal_link_inertias_kgm2(cfg, &model);
        let mut arm = FlexibleArm::new(model, joints).map_err(SetupError::Params)?;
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
        if let Some(c) = &cfg.plant.contact {
            // The config checked every value ContactPlane refuses.
            let plane = ContactPlane::from_params(c).expect("plant.contact was validated with the config");
            let tip = {
                let (model, ws) = arm.model_and_workspace();
                model.tip_pose(ws, &q0).pos
            };
            let depth = plane.penetration_m(&tip);
            if depth > 0.0 {
                return Err(SetupError::ContactAtStart {
                    tip_link: arm.model().tip_link().to_owned(),
                    depth_mm: depth * 1e3,
                });
            }
            arm.set_contact(Some(plane));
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
            nominal_link_inertia_kgm2,
            dx: ArmState::zeros(n),
            c_nm: vec![0.0; n],
            g_nm: vec![0.0; n],
            m_ii: vec![0.0; n],
        })
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.arm.dof()
    }
    /// The controller's nominal link inertias the truth's input-equivalent disturbance refers to
    /// [kg m^2].
    pub fn nominal_link_inertias_kgm2(&self) -> &[f64] {
        &self.nominal_link_inertia_kgm2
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
    pub fn safety_stop(&self) -> Option<SafetyStop> {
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
            self.m_ii[i] = m[(i, i)];
        }
        model.coriolis_torques(ws, &self.x.q_rad, &self.x.q_dot_rad_per_s, &mut self.c_nm);
        for (o, c) in out.iter_mut().zip(&self.c_nm) {
            *o += c;
        }
        Ok(())
    }

    /// Each joint's input-equivalent disturbance now (module doc), into `out` [Nm], given the
    /// coupling torques `coupling` that [`Self::coupling_torques`] just computed (its M(q)).
    fn input_disturbances(&mut self, coupling: &[f64], out: &mut [f64]) {
        let (model, ws) = self.arm.model_and_workspace();
        model.gravity_torques(ws, &self.x.q_rad, &mut self.g_nm);
        let t = self.t_s;
        for (i, p) in self.arm.joints().iter().enumerate() {
            let l = self.loads[i];
            let rho = l.offset + l.amplitude * (l.omega * t).sin();
            let tau = p.stiffness_nm_per_rad * (self.x.theta_rad[i] / p.gear_ratio - self.x.q_rad[i]);
            let link = self.g_nm[i] + coupling[i] + p.link_damping_nms_per_rad * self.x.q_dot_rad_per_s[i];
            let (mii, jn) = (self.m_ii[i], self.nominal_link_inertia_kgm2[i]);
            out[i] = -rho - p.motor_damping_nms_per_rad * self.x.theta_dot_rad_per_s[i]
                + p.gear_ratio * p.motor_inertia_kgm2 * (link / mii + tau * (1.0 / jn - 1.0 / mii));
        }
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
                self.stop = Some(SafetyStop::NonFinite);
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
            self.stop = Some(SafetyStop::NonFinite);
            return;
        }
        for (i, (&q, &v)) in self.x.q_rad.iter().zip(&self.x.q_dot_rad_per_s).enumerate() {
            if q.abs() > self.angle_limit_rad {
                self.stop = Some(SafetyStop::LinkAngle { joint: i, q_rad: q });
                return;
            }
            if v.abs() > self.velocity_limit_rad_s {
                self.stop = Some(SafetyStop::LinkVelocity { joint: i, q_rate_rad_s: v });
                return;
            }
            let (lower, upper, v_max) = self.urdf_limits[i];
            if !(lower..=upper).contains(&q) {
                self.stop = Some(SafetyStop::JointLimit { joint: i, q_rad: q });
                return;
            }
            if v.abs() > v_max {
                self.stop = Some(SafetyStop::JointVelocityLimit { joint: i, q_rate_rad_s: v });
                return;
            }
        }
    }
}

impl PlantModel for ArmPlant {
    fn joints(&self) -> usize {
        self.arm.dof()
    }
    fn time_s(&self) -> f64 {
        self.t_s
    }
    /// Each joint's torque sensor (the true torque plus `plant.torque_noise_std_nm` of Gaussian
    /// noise) and its encoders (both angles quantised to `plant.encoder_counts_per_rev`; the
    /// velocities as they are), as the paper's joint's sensors.
    fn read_sensors(&mut self, s: &mut JointSensorSample) {
        let n = self.arm.dof();
        self.arm.joint_torques(&self.x, &mut s.tau_nm[..n]);
        for (i, sensor) in self.sensors.iter_mut().enumerate() {
            let r = sensor.read_values(&SensorReading {
                tau_nm: s.tau_nm[i],
                motor_angle_rad: self.x.theta_rad[i],
                motor_velocity_rad_s: self.x.theta_dot_rad_per_s[i],
                link_angle_rad: self.x.q_rad[i],
                link_velocity_rad_s: self.x.q_dot_rad_per_s[i],
            });
            s.tau_nm[i] = r.tau_nm;
            s.motor_angle_rad[i] = r.motor_angle_rad;
            s.motor_velocity_rad_s[i] = r.motor_velocity_rad_s;
            s.link_angle_rad[i] = r.link_angle_rad;
            s.link_velocity_rad_s[i] = r.link_velocity_rad_s;
        }
    }
    fn read_truth(&mut self, t: &mut PlantTruth) {
        let n = self.arm.dof();
        t.q_rad[..n].copy_from_slice(&self.x.q_rad);
        t.q_rate_rad_s[..n].copy_from_slice(&self.x.q_dot_rad_per_s);
        t.theta_m_rad[..n].copy_from_slice(&self.x.theta_rad);
        t.theta_m_rate_rad_s[..n].copy_from_slice(&self.x.theta_dot_rad_per_s);
        self.arm.joint_torques(&self.x, &mut t.tau_true_nm[..n]);
        t.tau_m_applied_nm[..n].copy_from_slice(&self.tau_m_applied);
        self.motor_loads(&mut t.disturbance_nm[..n]);
        if self.coupling_torques(&mut t.coupling_nm[..n]).is_ok() {
            let (coupling, d) = (t.coupling_nm, &mut t.disturbance_equiv_nm[..n]);
            self.input_disturbances(&coupling[..n], d);
        } else {
            t.coupling_nm[..n].fill(f64::NAN);
            t.disturbance_equiv_nm[..n].fill(f64::NAN);
        }
        t.energy_j = self.energy_j();
        let (f, tip) = self.arm.contact_force(&self.x);
        (t.tip_x_m, t.tip_y_m, t.tip_z_m) = (tip.x, tip.y, tip.z);
        (t.contact_force_x_n, t.contact_force_y_n, t.contact_force_z_n) = (f.x, f.y, f.z);
    }
    fn apply(&mut self, tau_m_nm: &[f64]) {
        ArmPlant::apply(self, tau_m_nm);
    }
    /// The motor brakes: zero torque, the shafts held, the arm kept up by its loaded springs.
    fn engage_safe_state(&mut self) {
        self.engage_brakes();
    }
    fn safe_state(&self) -> &'static str {
        "motor brakes on every joint: zero torque, shafts held"
    }
    fn advance(&mut self, dt_s: f64) {
        ArmPlant::advance(self, dt_s);
    }
    fn safety_stop(&self) -> Option<SafetyStop> {
        self.stop
    }
    fn max_abs_applied_nm(&self) -> f64 {
        self.tau_m_applied.iter().fold(0.0, |m, t| m.max(t.abs()))
    }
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
pub fn step_response(with: &Trace, without: &Trace, t_step_s: f64, t_end_s: f64) -> Vec<StepResponse> {
    let n = with.n;
    assert_eq!(without.n, n, "two runs of the same arm");
    let first = with.t_s.iter().position(|&t| t >= t_step_s - WINDOW_TOLERANCE_S).unwrap_or(with.len());
    let end = with.t_s.iter().position(|&t| t >= t_end_s - WINDOW_TOLERANCE_S).unwrap_or(with.len()).min(without.len());
    (0..n)
        .map(|i| {
            let e = |tr: &Trace, k: usize| tr.tau_d_nm[k * n + i] - tr.tau_nm[k * n + i];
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
