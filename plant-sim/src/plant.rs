//! The simulated plant as the rest of the stack sees it: a joint that publishes sensor samples
//! and applies motor commands — what a real joint driver would do behind the same topics.
//!
//! It adds to the model what hardware has: an actuator torque clamp, and safety limits on link
//! angle and velocity. Leaving a limit (or a non-finite state) latches a *safety stop*: zero motor
//! torque from then on, flagged in every sample, with the reason kept for the report.

use crate::joint::{Disturbance, FlexibleJoint, JointModel};
use crate::sensors::JointSensors;
use flexjoint_common::config::Config;
use flexjoint_common::samples::{JointSensorSample, MotorCommand, PlantTruth, SampleCheck, sensor_status};

/// Why the plant stopped itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SafetyStop {
    /// |q| exceeded the limit [rad].
    LinkAngle(f64),
    /// |q'| exceeded the limit [rad/s].
    LinkVelocity(f64),
    /// The state became non-finite.
    NonFinite,
}

impl std::fmt::Display for SafetyStop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SafetyStop::LinkAngle(q) => write!(f, "link angle {q:.3} rad beyond its limit"),
            SafetyStop::LinkVelocity(v) => write!(f, "link velocity {v:.3} rad/s beyond its limit"),
            SafetyStop::NonFinite => write!(f, "state became non-finite"),
        }
    }
}

/// The simulated joint with sensors, limits and sample bookkeeping.
#[derive(Debug, Clone)]
pub struct PlantSim {
    joint: FlexibleJoint,
    sensors: JointSensors,
    torque_limit_nm: f64,
    angle_limit_rad: f64,
    velocity_limit_rad_s: f64,
    seq: u64,
    tau_m_applied: f64,
    cmd_seq: u64,
    loop_delay_ns: u64,
    status: u64,
    stop: Option<SafetyStop>,
    rejected_commands: u64,
}

impl PlantSim {
    /// The plant of the config, at rest at q = 0.
    pub fn new(cfg: &Config) -> Self {
        let model = JointModel::from(&cfg.joint);
        Self {
            joint: FlexibleJoint::new(model, Disturbance::from(&cfg.disturbance), cfg.plant.integration_step_s),
            sensors: JointSensors::new(&cfg.plant),
            torque_limit_nm: cfg.plant.motor_torque_limit_nm,
            angle_limit_rad: cfg.plant.link_angle_limit_rad,
            velocity_limit_rad_s: cfg.plant.link_velocity_limit_rad_per_s,
            seq: 0,
            tau_m_applied: 0.0,
            cmd_seq: u64::MAX,
            loop_delay_ns: 0,
            status: 0,
            stop: None,
            rejected_commands: 0,
        }
    }

    /// The underlying joint.
    pub fn joint(&self) -> &FlexibleJoint {
        &self.joint
    }

    /// The safety stop, if one happened.
    pub fn safety_stop(&self) -> Option<SafetyStop> {
        self.stop
    }

    /// Commands rejected as implausible so far.
    pub fn rejected_commands(&self) -> u64 {
        self.rejected_commands
    }

    /// Set or clear status bits that the caller owns (watchdog, shutdown).
    pub fn set_status(&mut self, bits: u64, on: bool) {
        if on { self.status |= bits } else { self.status &= !bits }
    }

    /// Read the sensors now and build the next sensor sample (stamped `stamp_ns`).
    pub fn sense(&mut self, stamp_ns: u64) -> JointSensorSample {
        let r = self.sensors.read(self.joint.model(), self.joint.state());
        let s = JointSensorSample {
            seq: self.seq,
            stamp_ns,
            sim_time_s: self.joint.time_s(),
            tau_nm: r.tau_nm,
            motor_angle_rad: r.motor_angle_rad,
            motor_velocity_rad_s: r.motor_velocity_rad_s,
            link_angle_rad: r.link_angle_rad,
            link_velocity_rad_s: r.link_velocity_rad_s,
            status: self.status,
        };
        self.seq += 1;
        s
    }

    /// Ground truth now, labelled with the seq of the last sensor sample.
    pub fn truth(&self, stamp_ns: u64) -> PlantTruth {
        let x = self.joint.state();
        PlantTruth {
            seq: self.seq.wrapping_sub(1),
            stamp_ns,
            sim_time_s: self.joint.time_s(),
            q_rad: x.q,
            q_rate_rad_s: x.q_dot,
            theta_m_rad: x.theta_m,
            theta_m_rate_rad_s: x.theta_m_dot,
            tau_true_nm: self.joint.joint_torque(),
            disturbance: self.joint.disturbance().value(self.joint.time_s()),
            // Fig. 2's input disturbance Td: the plant sees tau_m + Td, and rho_m enters eq. (2') with a
            // minus sign, so Td = -rho_m; d_hat estimates this (plus model error).
            disturbance_equiv_nm: -self.joint.disturbance_equiv_nm(),
            tau_m_applied_nm: self.tau_m_applied,
            cmd_seq: self.cmd_seq,
            loop_delay_ns: self.loop_delay_ns,
            status: self.status,
        }
    }

    /// Take a new command: from now on its torque (clamped to the actuator limit) is applied.
    /// An implausible command (NaN, inf, absurd) is rejected: the previous torque stays, the
    /// sample status says so. `loop_delay_ns` is arrival - stamp of the sensor sample answered.
    /// Returns whether it was applied.
    pub fn apply(&mut self, cmd: &MotorCommand, loop_delay_ns: u64) -> bool {
        if !cmd.is_plausible() {
            self.rejected_commands += 1;
            self.status |= sensor_status::COMMAND_REJECTED;
            return false;
        }
        self.status &= !sensor_status::COMMAND_REJECTED;
        self.tau_m_applied = cmd.tau_m_nm.clamp(-self.torque_limit_nm, self.torque_limit_nm);
        self.cmd_seq = cmd.seq;
        self.loop_delay_ns = loop_delay_ns;
        true
    }

    /// Reject a command that is not from the accepted commander (counted as rejected, flagged
    /// `COMMAND_REJECTED`; the applied torque is unchanged).
    pub fn reject_foreign(&mut self) {
        self.rejected_commands += 1;
        self.status |= sensor_status::COMMAND_REJECTED;
    }

    /// Apply zero torque (watchdog, shutdown) without a command.
    pub fn apply_safe_torque(&mut self) {
        self.tau_m_applied = 0.0;
    }

    /// The torque currently applied [Nm].
    pub fn applied_torque(&self) -> f64 {
        self.tau_m_applied
    }

    /// Integrate `dt_s` with the applied torque held, checking the safety limits after every RK4
    /// step (a long interval — a plant stalled by its OS — never overshoots a limit by more than
    /// one step). After a safety stop the torque is zero and the state is no longer integrated.
    /// The steps are the ones `FlexibleJoint::advance` takes for `dt_s` (bit for bit).
    pub fn advance(&mut self, dt_s: f64) {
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

    fn check_limits(&mut self) {
        let x = *self.joint.state();
        self.stop = if !x.is_finite() {
            Some(SafetyStop::NonFinite)
        } else if x.q.abs() > self.angle_limit_rad {
            Some(SafetyStop::LinkAngle(x.q))
        } else if x.q_dot.abs() > self.velocity_limit_rad_s {
            Some(SafetyStop::LinkVelocity(x.q_dot))
        } else {
            None
        };
        if self.stop.is_some() {
            self.tau_m_applied = 0.0;
            self.status |= sensor_status::SAFETY_STOP;
        }
    }
}

/// The drive's command watchdog, in simulated time: with no command for `timeout_s` of simulated
/// time, zero torque from exactly the last command + `timeout_s`, whatever happened to the
/// process's scheduling (a plant stalled for 500 ms integrates 5 ms with the old torque, then
/// zero). Armed by the first command.
#[derive(Debug, Clone)]
pub struct CommandWatchdog {
    timeout_s: f64,
    last_command_s: Option<f64>,
    tripped_at_s: Option<f64>,
}

impl CommandWatchdog {
    /// A watchdog of `timeout_s`, not armed yet.
    pub fn new(timeout_s: f64) -> Self {
        Self { timeout_s, last_command_s: None, tripped_at_s: None }
    }

    /// Integrate `plant` to simulated time `t_s` (nothing if it is there already). If the watchdog
    /// expires on the way, the plant integrates to the expiry with the held torque, then applies
    /// zero torque flagged `WATCHDOG_SAFE_TORQUE` for the rest. Returns `true` if it tripped now.
    pub fn advance_to(&mut self, plant: &mut PlantSim, t_s: f64) -> bool {
        let mut tripped = false;
        if let (Some(last), None) = (self.last_command_s, self.tripped_at_s) {
            let trip = last + self.timeout_s;
            if t_s > trip {
                let dt = trip - plant.joint().time_s();
                if dt > 0.0 {
                    plant.advance(dt);
                }
                plant.apply_safe_torque();
                plant.set_status(sensor_status::WATCHDOG_SAFE_TORQUE, true);
                self.tripped_at_s = Some(trip);
                tripped = true;
            }
        }
        let dt = t_s - plant.joint().time_s();
        if dt > 0.0 {
            plant.advance(dt);
        }
        tripped
    }

    /// A command arrives at simulated time `t_s` (the plant is integrated to it): re-arms the
    /// watchdog and clears a trip; returns the trip's time if there was one.
    pub fn command(&mut self, plant: &mut PlantSim, t_s: f64) -> Option<f64> {
        self.last_command_s = Some(t_s);
        let trip = self.tripped_at_s.take();
        if trip.is_some() {
            plant.set_status(sensor_status::WATCHDOG_SAFE_TORQUE, false);
        }
        trip
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn implausible_commands_never_reach_the_actuator() {
        let mut p = PlantSim::new(&Config::default());
        assert!(p.apply(&MotorCommand { tau_m_nm: 0.5, seq: 1, ..Default::default() }, 0));
        assert!(
            !p.apply(&MotorCommand { tau_m_nm: f64::NAN, seq: 2, ..Default::default() }, 0),
            "counted as not applied"
        );
        assert_eq!(p.applied_torque(), 0.5);
        assert_eq!(p.rejected_commands(), 1);
        assert!(p.sense(0).status_bits().has(sensor_status::COMMAND_REJECTED));
    }

    #[test]
    fn actuator_clamps_to_its_limit() {
        let mut p = PlantSim::new(&Config::default());
        p.apply(&MotorCommand { tau_m_nm: 1e4, ..Default::default() }, 0);
        assert_eq!(p.applied_torque(), 200.0);
    }

    #[test]
    fn leaving_a_limit_latches_a_safety_stop_with_zero_torque() {
        let mut cfg = Config::default();
        cfg.plant.link_angle_limit_rad = 0.05;
        cfg.disturbance.amplitude = 0.0;
        let mut p = PlantSim::new(&cfg);
        p.apply(&MotorCommand { tau_m_nm: 1.0, ..Default::default() }, 0); // swings the link up
        for _ in 0..2000 {
            p.advance(1e-3);
        }
        assert!(matches!(p.safety_stop(), Some(SafetyStop::LinkAngle(_))), "{:?}", p.safety_stop());
        assert_eq!(p.applied_torque(), 0.0);
        assert!(p.sense(0).status_bits().has(sensor_status::SAFETY_STOP));
    }

    #[test]
    fn limits_are_checked_every_rk4_step_of_a_long_interval() {
        let mut cfg = Config::default();
        cfg.plant.link_angle_limit_rad = 0.05;
        cfg.disturbance.amplitude = 0.0;
        let mut p = PlantSim::new(&cfg);
        p.apply(&MotorCommand { tau_m_nm: 50.0, ..Default::default() }, 0);
        p.advance(2.0); // one call, as after a 2 s stall of the process
        let Some(SafetyStop::LinkAngle(q)) = p.safety_stop() else { panic!("{:?}", p.safety_stop()) };
        // Stopped within one step of the limit, not 2 s of 50 Nm later.
        assert!(q.abs() < 0.051, "stopped at q = {q}");
        assert!(p.joint().time_s() < 1.0, "integrated to {} s past the limit", p.joint().time_s());
    }

    #[test]
    fn stepwise_limit_checks_keep_the_trajectory_bit_for_bit() {
        let cfg = Config::default();
        let mut a = PlantSim::new(&cfg);
        let mut joint = a.joint().clone();
        a.apply(&MotorCommand { tau_m_nm: 3.0, ..Default::default() }, 0);
        for dt in [1e-3, 0.37e-3, 2.5e-3, 1e-3] {
            a.advance(dt);
            joint.advance(3.0, dt);
        }
        assert_eq!(a.joint().state(), joint.state());
        assert_eq!(a.joint().time_s(), joint.time_s());
    }

    #[test]
    fn a_stalled_plant_holds_the_old_torque_only_until_the_watchdog_bound() {
        let mut cfg = Config::default();
        cfg.disturbance.amplitude = 0.0;
        let mut wd = CommandWatchdog::new(0.005);
        let mut p = PlantSim::new(&cfg);
        p.apply(&MotorCommand { tau_m_nm: -43.0, ..Default::default() }, 0);
        assert_eq!(wd.command(&mut p, 0.0), None);
        // 500 ms without a command in one go (the process was stopped).
        assert!(wd.advance_to(&mut p, 0.5));
        assert_eq!(p.applied_torque(), 0.0);
        assert!(p.sense(0).status_bits().has(sensor_status::WATCHDOG_SAFE_TORQUE));
        // The same as 5 ms of -43 Nm and 495 ms of zero.
        let mut r = PlantSim::new(&cfg);
        r.apply(&MotorCommand { tau_m_nm: -43.0, ..Default::default() }, 0);
        r.advance(0.005);
        r.apply_safe_torque();
        r.advance(0.5 - r.joint().time_s());
        assert_eq!(p.joint().state(), r.joint().state());
        assert!(!wd.advance_to(&mut p, 0.6), "trips once");
        // A command clears it.
        assert_eq!(wd.command(&mut p, 0.6), Some(0.005));
        assert!(!p.sense(0).status_bits().has(sensor_status::WATCHDOG_SAFE_TORQUE));
    }
}
