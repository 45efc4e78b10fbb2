//! The simulated plant as the rest of the stack sees it: joints that publish sensor samples and
//! apply motor commands — what a real joint driver does behind the same topics.
//!
//! Why two layers: the physics differs between the paper's one joint ([`JointPlant`], eqs. 1-3)
//! and an N-joint arm (`flexjoint_sim::arm::ArmPlant`), but what the stack asks of a plant does not:
//! [`Plant`] holds, once, the sample bookkeeping (sequence numbers, status bits, the command being
//! applied and its loop delay), the rule for a command (implausible or for another joint count:
//! rejected, counted, the previous torques kept; `STALE_SENSOR`: the safe state), and
//! [`CommandWatchdog`]. A model only says what its physics does ([`PlantModel`]).
//!
//! What hardware has, every model has: an actuator torque clamp per motor, safety limits on link
//! angle and velocity per joint (leaving one, or a non-finite state, latches a *safety stop*: zero
//! motor torque from then on, flagged in every sample, with the reason kept for the report), and a
//! *safe state* ([`PlantModel::engage_safe_state`]) that the watchdog and a controller that lost
//! its sensor ask for: zero torque for the paper's joint (it hangs), the motor brakes for an arm
//! (zero torque would drop it, docs/FAULTS.md).

use crate::joint::{Disturbance, FlexibleJoint, JointModel};
use crate::sensors::JointSensors;
use flexjoint_common::config::Config;
use flexjoint_common::samples::{
    JointSensorSample, MAX_JOINTS, MotorCommand, PlantTruth, SampleCheck, command_flags, sensor_status,
};

/// Why a plant stopped itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SafetyStop {
    /// |q_i| beyond `plant.link_angle_limit_rad`.
    LinkAngle {
        /// 0-based joint.
        joint: usize,
        /// Its angle [rad].
        q_rad: f64,
    },
    /// |q_i'| beyond `plant.link_velocity_limit_rad_per_s`.
    LinkVelocity {
        /// 0-based joint.
        joint: usize,
        /// Its velocity [rad/s].
        q_rate_rad_s: f64,
    },
    /// q_i outside the URDF joint's `<limit lower upper>` (an arm with `arm.enforce_urdf_limits`).
    JointLimit {
        /// 0-based joint.
        joint: usize,
        /// Its angle [rad].
        q_rad: f64,
    },
    /// |q_i'| beyond the URDF joint's `<limit velocity>`.
    JointVelocityLimit {
        /// 0-based joint.
        joint: usize,
        /// Its velocity [rad/s].
        q_rate_rad_s: f64,
    },
    /// The state became non-finite (or an arm's M(q) lost positive definiteness).
    NonFinite,
}

impl std::fmt::Display for SafetyStop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            SafetyStop::LinkAngle { joint, q_rad } => {
                write!(f, "joint {} link angle {q_rad:.3} rad beyond its limit", joint + 1)
            }
            SafetyStop::LinkVelocity { joint, q_rate_rad_s } => {
                write!(f, "joint {} link velocity {q_rate_rad_s:.3} rad/s beyond its limit", joint + 1)
            }
            SafetyStop::JointLimit { joint, q_rad } => {
                write!(f, "joint {} link angle {q_rad:.3} rad outside its URDF position limits", joint + 1)
            }
            SafetyStop::JointVelocityLimit { joint, q_rate_rad_s } => {
                write!(f, "joint {} link velocity {q_rate_rad_s:.3} rad/s beyond its URDF velocity limit", joint + 1)
            }
            SafetyStop::NonFinite => write!(f, "state became non-finite"),
        }
    }
}

/// The physics of a simulated plant of N joints. [`Plant`] steps it; every method is
/// allocation-free after construction (the plant's real-time loop calls them).
pub trait PlantModel {
    /// Joints N (1 ..= [`MAX_JOINTS`]).
    fn joints(&self) -> usize;
    /// Plant time since the scenario start [s].
    fn time_s(&self) -> f64;
    /// Read every joint's sensors now into `s`'s per-joint fields (`tau_nm`, the encoders), as
    /// they would read: noise and quantisation included. Each call draws the next noise sample.
    fn read_sensors(&mut self, s: &mut JointSensorSample);
    /// The ground truth now into `t`'s physical fields (state, true torques, applied torques,
    /// loads, input-equivalent disturbances, coupling, energy).
    fn read_truth(&mut self, t: &mut PlantTruth);
    /// Apply motor torques from now on (one per joint), each clamped to its actuator limit; a
    /// non-finite entry keeps that joint's previous torque. Leaves the safe state. Nothing after a
    /// safety stop.
    fn apply(&mut self, tau_m_nm: &[f64]);
    /// Enter the safe state until the next [`Self::apply`] (module docs).
    fn engage_safe_state(&mut self);
    /// What the safe state is, in words (for the events log).
    fn safe_state(&self) -> &'static str;
    /// Integrate `dt_s` with the applied torques held, checking the safety limits after every
    /// integration step (a plant stalled by its OS never overshoots a limit by more than a step).
    fn advance(&mut self, dt_s: f64);
    /// The safety stop, if one happened.
    fn safety_stop(&self) -> Option<SafetyStop>;
    /// The largest |applied motor torque| over the joints now [Nm].
    fn max_abs_applied_nm(&self) -> f64;
}

impl<M: PlantModel + ?Sized> PlantModel for Box<M> {
    fn joints(&self) -> usize {
        (**self).joints()
    }
    fn time_s(&self) -> f64 {
        (**self).time_s()
    }
    fn read_sensors(&mut self, s: &mut JointSensorSample) {
        (**self).read_sensors(s)
    }
    fn read_truth(&mut self, t: &mut PlantTruth) {
        (**self).read_truth(t)
    }
    fn apply(&mut self, tau_m_nm: &[f64]) {
        (**self).apply(tau_m_nm)
    }
    fn engage_safe_state(&mut self) {
        (**self).engage_safe_state()
    }
    fn safe_state(&self) -> &'static str {
        (**self).safe_state()
    }
    fn advance(&mut self, dt_s: f64) {
        (**self).advance(dt_s)
    }
    fn safety_stop(&self) -> Option<SafetyStop> {
        (**self).safety_stop()
    }
    fn max_abs_applied_nm(&self) -> f64 {
        (**self).max_abs_applied_nm()
    }
}

/// A simulated plant with the stack's bookkeeping: sensor samples out, motor commands in.
#[derive(Debug, Clone)]
pub struct Plant<M> {
    model: M,
    n: usize,
    seq: u64,
    cmd_seq: u64,
    loop_delay_ns: u64,
    status: u64,
    rejected_commands: u64,
    /// The last sensor sample and truth, written in place: a model writes its N joints, the rest of
    /// the samples' 32 slots stays zero (no 3.7 KB memset per period).
    sample: JointSensorSample,
    truth: PlantTruth,
}

impl<M: PlantModel> Plant<M> {
    /// The plant of `model`, before its first sample.
    pub fn new(model: M) -> Self {
        let n = model.joints().min(MAX_JOINTS);
        Self {
            model,
            n,
            seq: 0,
            cmd_seq: u64::MAX,
            loop_delay_ns: 0,
            status: 0,
            rejected_commands: 0,
            sample: JointSensorSample::default(),
            truth: PlantTruth::default(),
        }
    }

    /// The physics.
    pub fn model(&self) -> &M {
        &self.model
    }

    /// The physics, mutably (studies and tests that step a model by hand).
    pub fn model_mut(&mut self) -> &mut M {
        &mut self.model
    }

    /// Joints N.
    pub fn joints(&self) -> usize {
        self.n
    }

    /// Plant time [s].
    pub fn time_s(&self) -> f64 {
        self.model.time_s()
    }

    /// The safety stop, if one happened.
    pub fn safety_stop(&self) -> Option<SafetyStop> {
        self.model.safety_stop()
    }

    /// Commands rejected so far (implausible, for another joint count, or not from the commander).
    pub fn rejected_commands(&self) -> u64 {
        self.rejected_commands
    }

    /// Set or clear status bits that the caller owns (watchdog, shutdown).
    pub fn set_status(&mut self, bits: u64, on: bool) {
        if on { self.status |= bits } else { self.status &= !bits }
    }

    fn refresh_stop_bit(&mut self) {
        let stopped = self.model.safety_stop().is_some();
        self.set_status(sensor_status::SAFETY_STOP, stopped);
    }

    /// Read the sensors now into the next sensor sample (stamped `stamp_ns`), held by the plant
    /// until the next call.
    pub fn sense(&mut self, stamp_ns: u64) -> &JointSensorSample {
        self.refresh_stop_bit();
        let s = &mut self.sample;
        (s.seq, s.stamp_ns, s.sim_time_s) = (self.seq, stamp_ns, self.model.time_s());
        (s.joint_count, s.status) = (self.n as u64, self.status);
        self.model.read_sensors(s);
        self.seq += 1;
        &self.sample
    }

    /// Ground truth now, labelled with the seq of the last sensor sample, held by the plant until
    /// the next call.
    pub fn truth(&mut self, stamp_ns: u64) -> &PlantTruth {
        self.refresh_stop_bit();
        let t = &mut self.truth;
        (t.seq, t.stamp_ns, t.sim_time_s) = (self.seq.wrapping_sub(1), stamp_ns, self.model.time_s());
        (t.joint_count, t.status, t.cmd_seq, t.loop_delay_ns) =
            (self.n as u64, self.status, self.cmd_seq, self.loop_delay_ns);
        self.model.read_truth(t);
        &self.truth
    }

    /// [`Self::sense`] and then [`Self::truth`], both stamped `stamp_ns`.
    pub fn observe(&mut self, stamp_ns: u64) -> (&JointSensorSample, &PlantTruth) {
        self.sense(stamp_ns);
        self.truth(stamp_ns);
        (&self.sample, &self.truth)
    }

    /// Whether `cmd` may reach the actuators: plausible (finite, in range) and for this plant's
    /// number of joints.
    pub fn accepts(&self, cmd: &MotorCommand) -> bool {
        cmd.is_plausible() && cmd.joints() == self.n && cmd.joint_count == self.n as u64
    }

    /// Take a command: from now on its torques (clamped to the actuator limits) are applied; one
    /// flagged `STALE_SENSOR` (the controller has lost the sensor and commands zero torque) puts
    /// the plant in its safe state instead. A command the plant does not [accept](Self::accepts)
    /// is rejected: counted, `COMMAND_REJECTED` set, the previous torques kept. `loop_delay_ns`
    /// is arrival - stamp of the sensor sample answered. Returns whether it was applied.
    pub fn apply(&mut self, cmd: &MotorCommand, loop_delay_ns: u64) -> bool {
        if !self.accepts(cmd) {
            self.reject();
            return false;
        }
        self.status &= !sensor_status::COMMAND_REJECTED;
        if cmd.flag_bits().has(command_flags::STALE_SENSOR) {
            self.model.engage_safe_state();
        } else {
            self.model.apply(&cmd.tau_m_nm[..self.n]);
        }
        self.cmd_seq = cmd.seq;
        self.loop_delay_ns = loop_delay_ns;
        true
    }

    /// Reject a command without looking at it (a second commander's, or one the caller found
    /// implausible): counted, flagged `COMMAND_REJECTED`; the applied torques are unchanged.
    pub fn reject(&mut self) {
        self.rejected_commands += 1;
        self.status |= sensor_status::COMMAND_REJECTED;
    }

    /// Enter the safe state (watchdog, shutdown) without a command.
    pub fn engage_safe_state(&mut self) {
        self.model.engage_safe_state();
    }

    /// What the safe state is, in words.
    pub fn safe_state(&self) -> &'static str {
        self.model.safe_state()
    }

    /// Integrate `dt_s` with the applied torques held ([`PlantModel::advance`]).
    pub fn advance(&mut self, dt_s: f64) {
        self.model.advance(dt_s);
    }

    /// The largest |applied motor torque| now [Nm].
    pub fn max_abs_applied_nm(&self) -> f64 {
        self.model.max_abs_applied_nm()
    }
}

/// The paper's flexible joint (eqs. 1-3 with the tau/n fix) with its sensors, actuator clamp and
/// safety limits: a [`PlantModel`] of one joint, at rest at q = 0 (hanging, tau = 0) with zero
/// motor torque until the first command.
#[derive(Debug, Clone)]
pub struct JointPlant {
    joint: FlexibleJoint,
    sensors: JointSensors,
    torque_limit_nm: f64,
    angle_limit_rad: f64,
    velocity_limit_rad_s: f64,
    /// The DOB's nominal link inertia Jn (`controller.nominal_link_inertia_kgm2`): what the
    /// input-equivalent disturbance is defined against (docs/PHYSICS.md §4).
    nominal_link_inertia_kgm2: f64,
    tau_m_applied: f64,
    stop: Option<SafetyStop>,
}

impl JointPlant {
    /// The joint of the config's `[joint]`, `[disturbance]` and `[plant]`.
    pub fn new(cfg: &Config) -> Self {
        let model = JointModel::from(&cfg.joint);
        Self {
            joint: FlexibleJoint::new(model, Disturbance::from(&cfg.disturbance), cfg.plant.integration_step_s),
            sensors: JointSensors::new(&cfg.plant),
            torque_limit_nm: cfg.plant.motor_torque_limit_nm,
            angle_limit_rad: cfg.plant.link_angle_limit_rad,
            velocity_limit_rad_s: cfg.plant.link_velocity_limit_rad_per_s,
            nominal_link_inertia_kgm2: cfg.controller.nominal_link_inertia_kgm2,
            tau_m_applied: 0.0,
            stop: None,
        }
    }

    /// The underlying joint.
    pub fn joint(&self) -> &FlexibleJoint {
        &self.joint
    }

    /// The torque currently applied [Nm].
    pub fn applied_torque(&self) -> f64 {
        self.tau_m_applied
    }

    /// The input-equivalent disturbance of the DOB's nominal plant now (docs/PHYSICS.md §4):
    /// with tau'' = b (tau_m + d) - a_n tau and a_n = ks (1/(n^2 Jm) + 1/Jn),
    /// d = -rho_m - bm theta_m' + n Jm [(m g l sin q + bl q')/Jl + tau (1/Jn - 1/Jl)] [Nm].
    pub fn input_disturbance_nm(&self) -> f64 {
        let (m, x) = (self.joint.model(), self.joint.state());
        let tau = m.joint_torque(x);
        let link = m.mgl() * x.q.sin() + m.bl * x.q_dot;
        -self.joint.disturbance_equiv_nm() - m.bm * x.theta_m_dot
            + m.n * m.jm * (link / m.jl + tau * (1.0 / self.nominal_link_inertia_kgm2 - 1.0 / m.jl))
    }

    fn check_limits(&mut self) {
        let x = *self.joint.state();
        self.stop = if !x.is_finite() {
            Some(SafetyStop::NonFinite)
        } else if x.q.abs() > self.angle_limit_rad {
            Some(SafetyStop::LinkAngle { joint: 0, q_rad: x.q })
        } else if x.q_dot.abs() > self.velocity_limit_rad_s {
            Some(SafetyStop::LinkVelocity { joint: 0, q_rate_rad_s: x.q_dot })
        } else {
            None
        };
        if self.stop.is_some() {
            self.tau_m_applied = 0.0;
        }
    }
}

impl PlantModel for JointPlant {
    fn joints(&self) -> usize {
        1
    }
    fn time_s(&self) -> f64 {
        self.joint.time_s()
    }
    fn read_sensors(&mut self, s: &mut JointSensorSample) {
        let r = self.sensors.read(self.joint.model(), self.joint.state());
        s.tau_nm[0] = r.tau_nm;
        s.motor_angle_rad[0] = r.motor_angle_rad;
        s.motor_velocity_rad_s[0] = r.motor_velocity_rad_s;
        s.link_angle_rad[0] = r.link_angle_rad;
        s.link_velocity_rad_s[0] = r.link_velocity_rad_s;
    }
    fn read_truth(&mut self, t: &mut PlantTruth) {
        let x = self.joint.state();
        t.q_rad[0] = x.q;
        t.q_rate_rad_s[0] = x.q_dot;
        t.theta_m_rad[0] = x.theta_m;
        t.theta_m_rate_rad_s[0] = x.theta_m_dot;
        t.tau_true_nm[0] = self.joint.joint_torque();
        t.tau_m_applied_nm[0] = self.tau_m_applied;
        t.disturbance_nm[0] = self.joint.disturbance_equiv_nm();
        t.disturbance_equiv_nm[0] = self.input_disturbance_nm();
        t.energy_j = self.joint.model().energy(x);
    }
    fn apply(&mut self, tau_m_nm: &[f64]) {
        if self.stop.is_none() && tau_m_nm[0].is_finite() {
            self.tau_m_applied = tau_m_nm[0].clamp(-self.torque_limit_nm, self.torque_limit_nm);
        }
    }
    fn engage_safe_state(&mut self) {
        self.tau_m_applied = 0.0;
    }
    fn safe_state(&self) -> &'static str {
        "zero motor torque"
    }
    /// The steps are the ones `FlexibleJoint::advance` takes for `dt_s` (bit for bit).
    fn advance(&mut self, dt_s: f64) {
        let h_s = self.joint.step_s();
        let eps = 1e-9 * h_s;
        let mut left = dt_s;
        while left > eps && self.stop.is_none() {
            let h = if left >= h_s - eps { h_s } else { left };
            self.joint.advance(self.tau_m_applied, h);
            left -= h;
            self.check_limits();
        }
    }
    fn safety_stop(&self) -> Option<SafetyStop> {
        self.stop
    }
    fn max_abs_applied_nm(&self) -> f64 {
        self.tau_m_applied.abs()
    }
}

/// The drive's command watchdog, in simulated time: with no command for `timeout_s` of simulated
/// time, the plant's safe state from exactly the last command + `timeout_s`, whatever happened
/// to the process's scheduling (a plant stalled for 500 ms integrates 5 ms with the old torques,
/// then the safe state), flagged `WATCHDOG_SAFE_TORQUE` until a command comes. Armed by the first
/// command. The one watchdog of every plant; its trips are counted here.
#[derive(Debug, Clone)]
pub struct CommandWatchdog {
    timeout_s: f64,
    last_command_s: Option<f64>,
    tripped_at_s: Option<f64>,
    trips: u64,
    longest_s: f64,
}

impl CommandWatchdog {
    /// A watchdog of `timeout_s`, not armed yet.
    pub fn new(timeout_s: f64) -> Self {
        Self { timeout_s, last_command_s: None, tripped_at_s: None, trips: 0, longest_s: 0.0 }
    }

    /// Integrate `plant` to simulated time `t_s` (nothing if it is there already). If the watchdog
    /// expires on the way, the plant integrates to the expiry with the held torques, then enters
    /// its safe state for the rest. Returns `true` if it tripped now.
    pub fn advance_to<M: PlantModel>(&mut self, plant: &mut Plant<M>, t_s: f64) -> bool {
        let mut tripped = false;
        if let (Some(last), None) = (self.last_command_s, self.tripped_at_s) {
            let trip = last + self.timeout_s;
            if t_s > trip {
                let dt = trip - plant.time_s();
                if dt > 0.0 {
                    plant.advance(dt);
                }
                plant.engage_safe_state();
                plant.set_status(sensor_status::WATCHDOG_SAFE_TORQUE, true);
                self.tripped_at_s = Some(trip);
                self.trips += 1;
                tripped = true;
            }
        }
        let dt = t_s - plant.time_s();
        if dt > 0.0 {
            plant.advance(dt);
        }
        tripped
    }

    /// A command arrives at simulated time `t_s` (the plant is integrated to it): re-arms the
    /// watchdog and clears a trip; returns the trip's time if there was one.
    pub fn command<M: PlantModel>(&mut self, plant: &mut Plant<M>, t_s: f64) -> Option<f64> {
        self.last_command_s = Some(t_s);
        let trip = self.tripped_at_s.take();
        if let Some(at) = trip {
            self.longest_s = self.longest_s.max(t_s - at);
            plant.set_status(sensor_status::WATCHDOG_SAFE_TORQUE, false);
        }
        trip
    }

    /// Times it tripped so far.
    pub fn trips(&self) -> u64 {
        self.trips
    }

    /// The longest time in the safe state so far [s] (a trip cleared by a command).
    pub fn longest_safe_state_s(&self) -> f64 {
        self.longest_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::samples::per_joint;

    fn cmd(seq: u64, tau: f64) -> MotorCommand {
        MotorCommand { seq, joint_count: 1, tau_m_nm: per_joint(&[tau]), ..Default::default() }
    }

    fn plant(cfg: &Config) -> Plant<JointPlant> {
        Plant::new(JointPlant::new(cfg))
    }

    #[test]
    fn implausible_commands_never_reach_the_actuator() {
        let mut p = plant(&Config::default());
        assert!(p.apply(&cmd(1, 0.5), 0));
        assert!(!p.apply(&cmd(2, f64::NAN), 0), "counted as not applied");
        assert!(!p.apply(&MotorCommand { joint_count: 2, ..cmd(3, 0.1) }, 0), "another joint count");
        assert_eq!(p.model().applied_torque(), 0.5);
        assert_eq!(p.rejected_commands(), 2);
        assert!(p.sense(0).status_bits().has(sensor_status::COMMAND_REJECTED));
        assert!(p.apply(&cmd(4, 0.25), 0));
        assert!(!p.sense(0).status_bits().has(sensor_status::COMMAND_REJECTED), "cleared by an applied one");
    }

    #[test]
    fn actuator_clamps_to_its_limit() {
        let mut p = plant(&Config::default());
        p.apply(&cmd(0, 1e4), 0);
        assert_eq!(p.model().applied_torque(), 200.0);
    }

    #[test]
    fn a_stale_sensor_command_is_the_safe_state_zero_torque_for_the_paper_joint() {
        let mut p = plant(&Config::default());
        p.apply(&cmd(0, 3.0), 0);
        let stale = MotorCommand { flags: command_flags::STALE_SENSOR, ..cmd(1, 7.0) };
        assert!(p.apply(&stale, 0));
        assert_eq!(p.model().applied_torque(), 0.0, "not the 7 Nm it carries");
    }

    #[test]
    fn leaving_a_limit_latches_a_safety_stop_with_zero_torque() {
        let mut cfg = Config::default();
        cfg.plant.link_angle_limit_rad = 0.05;
        cfg.disturbance.amplitude = 0.0;
        let mut p = plant(&cfg);
        p.apply(&cmd(0, 1.0), 0); // swings the link up
        for _ in 0..2000 {
            p.advance(1e-3);
        }
        assert!(matches!(p.safety_stop(), Some(SafetyStop::LinkAngle { joint: 0, .. })), "{:?}", p.safety_stop());
        assert_eq!(p.model().applied_torque(), 0.0);
        assert!(p.sense(0).status_bits().has(sensor_status::SAFETY_STOP));
        assert!(!p.apply(&cmd(1, f64::NAN), 0));
        assert!(p.apply(&cmd(2, 5.0), 0) && p.model().applied_torque() == 0.0, "nothing after a stop");
    }

    #[test]
    fn limits_are_checked_every_rk4_step_of_a_long_interval() {
        let mut cfg = Config::default();
        cfg.plant.link_angle_limit_rad = 0.05;
        cfg.disturbance.amplitude = 0.0;
        let mut p = plant(&cfg);
        p.apply(&cmd(0, 50.0), 0);
        p.advance(2.0); // one call, as after a 2 s stall of the process
        let Some(SafetyStop::LinkAngle { q_rad, .. }) = p.safety_stop() else { panic!("{:?}", p.safety_stop()) };
        // Stopped within one step of the limit, not 2 s of 50 Nm later.
        assert!(q_rad.abs() < 0.051, "stopped at q = {q_rad}");
        assert!(p.time_s() < 1.0, "integrated to {} s past the limit", p.time_s());
    }

    #[test]
    fn stepwise_limit_checks_keep_the_trajectory_bit_for_bit() {
        let cfg = Config::default();
        let mut a = plant(&cfg);
        let mut joint = a.model().joint().clone();
        a.apply(&cmd(0, 3.0), 0);
        for dt in [1e-3, 0.37e-3, 2.5e-3, 1e-3] {
            a.advance(dt);
            joint.advance(3.0, dt);
        }
        assert_eq!(a.model().joint().state(), joint.state());
        assert_eq!(a.time_s(), joint.time_s());
    }

    #[test]
    fn a_stalled_plant_holds_the_old_torque_only_until_the_watchdog_bound() {
        let mut cfg = Config::default();
        cfg.disturbance.amplitude = 0.0;
        let mut wd = CommandWatchdog::new(0.005);
        let mut p = plant(&cfg);
        p.apply(&cmd(0, -43.0), 0);
        assert_eq!(wd.command(&mut p, 0.0), None);
        // 500 ms without a command in one go (the process was stopped).
        assert!(wd.advance_to(&mut p, 0.5));
        assert_eq!(p.model().applied_torque(), 0.0);
        assert!(p.sense(0).status_bits().has(sensor_status::WATCHDOG_SAFE_TORQUE));
        // The same as 5 ms of -43 Nm and 495 ms of zero.
        let mut r = plant(&cfg);
        r.apply(&cmd(0, -43.0), 0);
        r.advance(0.005);
        r.engage_safe_state();
        r.advance(0.5 - r.time_s());
        assert_eq!(p.model().joint().state(), r.model().joint().state());
        assert!(!wd.advance_to(&mut p, 0.6), "trips once");
        // A command clears it.
        assert_eq!(wd.command(&mut p, 0.6), Some(0.005));
        assert!(!p.sense(0).status_bits().has(sensor_status::WATCHDOG_SAFE_TORQUE));
        assert_eq!(wd.trips(), 1);
        assert!((wd.longest_safe_state_s() - 0.595).abs() < 1e-12);
    }

    /// docs/PHYSICS.md §4: the input-equivalent disturbance d is what the DOB's nominal plant
    /// tau'' = b (tau_m + d) - a_n tau needs to produce the joint's real tau''. Checked on a moving
    /// joint (gravity, both dampings, a load on the motor shaft, Jn != Jl) against tau'' taken by
    /// central differences of the simulated torque, and at rest against a_n tau / b - tau_m.
    #[test]
    fn the_input_equivalent_disturbance_drives_the_nominal_plant_as_the_joint_moves() {
        let mut cfg = Config::default();
        (cfg.disturbance.amplitude, cfg.disturbance.offset) = (0.0, 0.3);
        (cfg.joint.motor_damping_nms_per_rad, cfg.joint.link_damping_nms_per_rad) = (0.01, 0.05);
        cfg.plant.integration_step_s = 1e-5;
        let j = &cfg.joint;
        let (ks, n, jm, jn) =
            (j.stiffness_nm_per_rad, j.gear_ratio, j.motor_inertia_kgm2, cfg.controller.nominal_link_inertia_kgm2);
        let (an, b) = (ks * (1.0 / (n * n * jm) + 1.0 / jn), ks / (n * jm));
        let tau_m = 0.2;
        // Moving: q = 0.3 rad at 0.5 rad/s, a 2 Nm spring, the motor 0.1 rad/s faster than n q'.
        let mut model = JointPlant::new(&cfg);
        let x0 =
            crate::joint::JointState { q: 0.3, q_dot: 0.5, theta_m: n * (0.3 + 2.0 / ks), theta_m_dot: n * 0.5 + 0.1 };
        model.joint = model.joint.clone().with_state(x0);
        let mut p = Plant::new(model);
        p.apply(&cmd(0, tau_m), 0);
        let h = 1e-5;
        let tau0 = p.truth(0).tau_true_nm[0];
        p.advance(h);
        let t1 = *p.truth(0);
        p.advance(h);
        let tau2 = p.truth(0).tau_true_nm[0];
        let (tau1, d) = (t1.tau_true_nm[0], t1.disturbance_equiv_nm[0]);
        let tau_ddot = (tau0 - 2.0 * tau1 + tau2) / (h * h);
        let from_nominal = (tau_ddot + an * tau1) / b - tau_m;
        assert!((d - from_nominal).abs() < 1e-4, "d {d} Nm, from the nominal plant {from_nominal} Nm");
        // Each term matters: without the load or the frictions the check fails by more than 100x.
        assert!((d + 0.3 - from_nominal).abs() > 1e-2 && (d + 0.01 * x0.theta_m_dot - from_nominal).abs() > 1e-2);
        // At rest at a static equilibrium under the load: d = a_n tau / b - tau_m.
        let tau = 5.0;
        let rest = JointModel::from(&cfg.joint).static_equilibrium(tau).unwrap();
        let mut model = JointPlant::new(&cfg);
        model.joint = model.joint.clone().with_state(rest);
        let mut p = Plant::new(model);
        let holding = tau / n + 0.3;
        p.apply(&cmd(0, holding), 0);
        let d = p.truth(0).disturbance_equiv_nm[0];
        assert!(
            (d - (an / b * tau - holding)).abs() < 1e-12 * d.abs(),
            "d {d}, a_n tau / b - tau_m {}",
            an / b * tau - holding
        );
    }
}
