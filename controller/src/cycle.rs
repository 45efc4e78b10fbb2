//! One control cycle in the stack's own vocabulary: a sensor sample in, a motor command and the
//! controller state out. The real-time process, the lockstep process and `flexjoint simulate` all
//! call [`ControlCycle::run`], which is why lockstep reproduces `simulate` bit for bit.

use crate::torque::{ControlInput, TorqueController};
use flexjoint_common::config::Config;
use flexjoint_common::samples::{ControllerState, JointSensorSample, MotorCommand, SampleCheck, command_flags};

/// The torque controller plus the bookkeeping of commands.
#[derive(Debug, Clone)]
pub struct ControlCycle {
    controller: TorqueController,
    seq: u64,
    rejected_samples: u64,
    started: bool,
}

impl ControlCycle {
    /// Build from the config.
    pub fn new(cfg: &Config) -> Self {
        Self { controller: TorqueController::new(cfg), seq: 0, rejected_samples: 0, started: false }
    }

    /// The controller inside.
    pub fn controller(&self) -> &TorqueController {
        &self.controller
    }

    /// Sensor samples rejected as implausible so far.
    pub fn rejected_samples(&self) -> u64 {
        self.rejected_samples
    }

    /// Commands issued so far.
    pub fn commands_issued(&self) -> u64 {
        self.seq
    }

    /// Swap in a controller built from changed parameters, bumplessly ([`TorqueController::retune`]).
    pub fn retune(&mut self, controller: TorqueController) {
        self.controller.retune(controller);
    }

    /// Start over bumplessly at the next sample (after the plant applied zero torque for a while:
    /// a stale sensor, a controller restart).
    pub fn restart(&mut self) {
        self.started = false;
    }

    /// Compute the answer to one sensor sample. The scenario time is the sample's `sim_time_s`.
    /// An implausible sample is not used: the last safe command is repeated, flagged.
    ///
    /// The first plausible sample (of a run, or after [`Self::restart`]) resets the DOB to its
    /// steady state for the measured tau and a zero motor torque — what the plant applied before
    /// any command, or under its watchdog — so d_hat starts at its steady value (an/b) tau instead
    /// of a transient from zero: the first command is u - (an/b) tau. At rest with tau = 0 this is
    /// the cold start, so `simulate` and lockstep are unchanged by it. Allocation-free.
    #[inline]
    pub fn run(&mut self, s: &JointSensorSample, stamp_ns: u64) -> (MotorCommand, ControllerState) {
        if !self.started && s.is_plausible() {
            self.controller.reset(s.tau_nm);
            self.started = true;
        }
        let out = if s.is_plausible() {
            self.controller.step(&ControlInput {
                t_s: s.sim_time_s,
                tau_nm: s.tau_nm,
                motor_velocity_rad_s: s.motor_velocity_rad_s,
                link_velocity_rad_s: s.link_velocity_rad_s,
            })
        } else {
            self.rejected_samples += 1;
            let mut held = *self.controller.last_output();
            held.flags |= command_flags::INPUT_REJECTED;
            held
        };
        let seq = self.seq;
        self.seq += 1;
        let cmd = MotorCommand {
            seq,
            sensor_seq: s.seq,
            stamp_ns,
            tau_m_nm: out.tau_m,
            mode: self.controller.mode().code(),
            flags: out.flags,
        };
        let state = ControllerState {
            seq,
            sensor_seq: s.seq,
            stamp_ns,
            tau_d_nm: out.tau_d,
            tau_d_rate_nm_s: out.tau_d_rate,
            tau_nm: out.tau,
            tau_rate_nm_s: out.tau_rate,
            e_nm: out.e,
            u_nm: out.u,
            d_hat_nm: out.d_hat,
            tau_m_nm: out.tau_m,
            wake_latency_ns: 0,
            exec_ns: 0,
            flags: out.flags,
        };
        (cmd, state)
    }
}

impl ControlCycle {
    /// The safe command while the sensor is stale: zero motor torque, flagged `STALE_SENSOR`, and
    /// the matching controller state (so the state stream has one entry per command).
    #[inline]
    pub fn stale_command(&mut self, last_sensor_seq: u64, stamp_ns: u64) -> (MotorCommand, ControllerState) {
        let seq = self.seq;
        self.seq += 1;
        let flags = command_flags::STALE_SENSOR;
        let cmd = MotorCommand {
            seq,
            sensor_seq: last_sensor_seq,
            stamp_ns,
            tau_m_nm: 0.0,
            mode: self.controller.mode().code(),
            flags,
        };
        let state = ControllerState { seq, sensor_seq: last_sensor_seq, stamp_ns, flags, ..Default::default() };
        (cmd, state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn implausible_sample_repeats_the_last_command_flagged() {
        let mut c = ControlCycle::new(&Config::default());
        let (good, _) = c.run(&JointSensorSample { seq: 0, tau_nm: 0.2, ..Default::default() }, 1);
        let (bad, st) = c.run(&JointSensorSample { seq: 1, tau_nm: f64::INFINITY, ..Default::default() }, 2);
        assert_eq!(bad.tau_m_nm, good.tau_m_nm);
        assert!(bad.flag_bits().has(command_flags::INPUT_REJECTED) && st.flags == bad.flags);
        assert_eq!((bad.seq, bad.sensor_seq, c.rejected_samples()), (1, 1, 1));
    }
}
