//! The sample layouts of every topic: the wire contract between processes.
//!
//! Why here and nowhere else: iceoryx2 records each service's payload type name, size and
//! alignment, and refuses (`IncompatibleTypes`) a port whose type differs. Declaring the structs
//! once, `#[repr(C)]`, with an explicit, versioned `type_name`, makes "the same struct" the same
//! for every process, including a future real joint driver. Change a layout ⇒ bump the `_vN` in
//! its type name; the layout tests in this module pin size, alignment and name.
//!
//! All fields are 8 bytes wide (u64/f64) so there is no padding to leak or misread.
//! Times: `*_stamp_ns` are CLOCK_MONOTONIC nanoseconds (see [`crate::clock`]); `sim_time_s` is
//! the plant's own time since the start of the scenario.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Bits of [`JointSensorSample::status`].
pub mod sensor_status {
    /// The plant's command watchdog fired: it applies zero motor torque.
    pub const WATCHDOG_SAFE_TORQUE: u64 = 1 << 0;
    /// The plant left a safety limit and stopped (zero torque, state frozen).
    pub const SAFETY_STOP: u64 = 1 << 1;
    /// The plant rejected the last command (non-finite or out of range) and kept the previous one.
    pub const COMMAND_REJECTED: u64 = 1 << 2;
    /// This is the last sample: the plant is shutting down.
    pub const SHUTDOWN: u64 = 1 << 3;
}

/// Bits of [`MotorCommand::flags`] and [`ControllerState::flags`].
pub mod command_flags {
    /// The controller's input was non-finite or out of range: it holds its last safe output.
    pub const INPUT_REJECTED: u64 = 1 << 0;
    /// The command was clamped by the controller's torque limit.
    pub const SATURATED: u64 = 1 << 1;
    /// The sensor sample was older than the stale bound: zero torque commanded.
    pub const STALE_SENSOR: u64 = 1 << 2;
    /// This is the last command: the controller is shutting down.
    pub const SHUTDOWN: u64 = 1 << 3;
}

/// Sensor sample from the joint (plant → controller, logger), published once per period.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
#[type_name("flexjoint::JointSensorSample_v1")]
pub struct JointSensorSample {
    /// Sequence number, 0 for the first sample of a run, +1 per sample.
    pub seq: u64,
    /// CLOCK_MONOTONIC time the state was sampled [ns].
    pub stamp_ns: u64,
    /// Plant time of the sample since the scenario start [s].
    pub sim_time_s: f64,
    /// Joint torque from the torque sensor, tau = ks (theta_m/n - q) (eq. 3) [Nm].
    pub tau_nm: f64,
    /// Motor encoder angle theta_m (motor side, before the gear) [rad].
    pub motor_angle_rad: f64,
    /// Motor encoder velocity theta_m' [rad/s].
    pub motor_velocity_rad_s: f64,
    /// Link encoder angle q (0 = hanging down) [rad].
    pub link_angle_rad: f64,
    /// Link encoder velocity q' [rad/s].
    pub link_velocity_rad_s: f64,
    /// [`sensor_status`] bits.
    pub status: u64,
}

/// Motor torque command (controller → plant, logger).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
#[type_name("flexjoint::MotorCommand_v1")]
pub struct MotorCommand {
    /// Sequence number of the command, +1 per command.
    pub seq: u64,
    /// `seq` of the sensor sample this command answers.
    pub sensor_seq: u64,
    /// CLOCK_MONOTONIC time of publication [ns].
    pub stamp_ns: u64,
    /// Commanded motor torque tau_m [Nm].
    pub tau_m_nm: f64,
    /// The control mode: 0 = pd, 1 = pd+dob, 2 = pd+dob+ff.
    pub mode: u64,
    /// [`command_flags`] bits.
    pub flags: u64,
}

/// The controller's internals for logging (controller → logger), once per cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
#[type_name("flexjoint::ControllerState_v1")]
pub struct ControllerState {
    /// Equal to the [`MotorCommand::seq`] published in the same cycle.
    pub seq: u64,
    /// `seq` of the sensor sample used.
    pub sensor_seq: u64,
    /// CLOCK_MONOTONIC time of publication [ns].
    pub stamp_ns: u64,
    /// Desired joint torque tau_d [Nm].
    pub tau_d_nm: f64,
    /// Desired joint torque rate tau_d' [Nm/s].
    pub tau_d_rate_nm_s: f64,
    /// Measured joint torque tau [Nm].
    pub tau_nm: f64,
    /// Joint torque rate tau' used by the D term [Nm/s].
    pub tau_rate_nm_s: f64,
    /// Tracking error e = tau_d - tau [Nm].
    pub e_nm: f64,
    /// PD (+ feedforward) output u [Nm].
    pub u_nm: f64,
    /// Disturbance estimate d_hat (0 without DOB) [Nm].
    pub d_hat_nm: f64,
    /// Commanded motor torque tau_m = u - d_hat, after saturation [Nm].
    pub tau_m_nm: f64,
    /// Wake-up latency of this cycle (actual wake - deadline) [ns]; 0 in lockstep.
    pub wake_latency_ns: u64,
    /// Execution time of this cycle (wake - command published) [ns]; 0 in lockstep.
    pub exec_ns: u64,
    /// [`command_flags`] bits.
    pub flags: u64,
}

/// Ground truth of the simulated plant for logging (plant → logger), once per period.
///
/// A real joint driver does not publish this topic; everything else it must publish.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
#[type_name("flexjoint::PlantTruth_v1")]
pub struct PlantTruth {
    /// Equal to the [`JointSensorSample::seq`] published at the same tick.
    pub seq: u64,
    /// CLOCK_MONOTONIC time of the state [ns].
    pub stamp_ns: u64,
    /// Plant time since the scenario start [s].
    pub sim_time_s: f64,
    /// Link angle q [rad].
    pub q_rad: f64,
    /// Link velocity q' [rad/s].
    pub q_rate_rad_s: f64,
    /// Motor angle theta_m [rad].
    pub theta_m_rad: f64,
    /// Motor velocity theta_m' [rad/s].
    pub theta_m_rate_rad_s: f64,
    /// True joint torque (before sensor noise) [Nm].
    pub tau_true_nm: f64,
    /// Disturbance applied at this instant, rho_m(t) (unit per placement).
    pub disturbance: f64,
    /// The disturbance as the DOB sees it: Fig. 2's input disturbance Td [Nm], i.e. -rho_m for
    /// `motor` placement and -d/b for `lumped` (the plant sees tau_m + Td). Plot it against d_hat:
    /// the DOB estimates Td plus the model error (gravity, the Jl error, bm).
    pub disturbance_equiv_nm: f64,
    /// Motor torque being applied (after the plant's clamp) [Nm].
    pub tau_m_applied_nm: f64,
    /// `seq` of the command being applied (u64::MAX before the first one).
    pub cmd_seq: u64,
    /// Loop delay of that command: its arrival - the stamp of the sensor sample it answers [ns].
    pub loop_delay_ns: u64,
    /// [`sensor_status`] bits.
    pub status: u64,
}

/// Once-per-second timing summary of a real-time process (→ logger, launch's live view).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
#[type_name("flexjoint::TimingSummary_v1")]
pub struct TimingSummary {
    /// +1 per summary.
    pub seq: u64,
    /// CLOCK_MONOTONIC time of publication [ns].
    pub stamp_ns: u64,
    /// Cycles run so far.
    pub cycles: u64,
    /// Periods skipped because a cycle overran, so far.
    pub missed_periods: u64,
    /// Wake-up latency p50 since start [ns].
    pub wake_p50_ns: u64,
    /// Wake-up latency p99 since start [ns].
    pub wake_p99_ns: u64,
    /// Wake-up latency max since start [ns].
    pub wake_max_ns: u64,
    /// Execution time p99 since start [ns].
    pub exec_p99_ns: u64,
    /// Execution time max since start [ns].
    pub exec_max_ns: u64,
    /// RMS of the tracking error over the last second [Nm].
    pub rms_e_nm: f64,
}

/// Severity of a [`LogEvent`], with the numbers of `foxglove.Log`.
pub mod log_level {
    /// Debug.
    pub const DEBUG: u64 = 1;
    /// Info.
    pub const INFO: u64 = 2;
    /// Warning.
    pub const WARNING: u64 = 3;
    /// Error.
    pub const ERROR: u64 = 4;
    /// Fatal.
    pub const FATAL: u64 = 5;
}

/// Bytes of [`LogEvent::source`].
pub const LOG_SOURCE_LEN: usize = 16;
/// Bytes of [`LogEvent::text`].
pub const LOG_TEXT_LEN: usize = 232;

/// A text event (start, stop, fault, refused real-time setting) for the logger's `/log` channel.
/// Published outside the real-time cycle only. Fixed size: text is UTF-8, NUL-padded, truncated at
/// a character boundary.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flexjoint::LogEvent_v1")]
pub struct LogEvent {
    /// +1 per event of one publisher.
    pub seq: u64,
    /// CLOCK_MONOTONIC time [ns].
    pub stamp_ns: u64,
    /// A [`log_level`] value.
    pub level: u64,
    /// Process role, NUL-padded.
    pub source: [u8; LOG_SOURCE_LEN],
    /// Message, NUL-padded.
    pub text: [u8; LOG_TEXT_LEN],
}

impl Default for LogEvent {
    fn default() -> Self {
        Self { seq: 0, stamp_ns: 0, level: 0, source: [0; LOG_SOURCE_LEN], text: [0; LOG_TEXT_LEN] }
    }
}

impl LogEvent {
    /// Build an event; `source` and `text` are truncated to fit.
    pub fn new(seq: u64, stamp_ns: u64, level: u64, source: &str, text: &str) -> Self {
        let mut e = Self { seq, stamp_ns, level, ..Default::default() };
        copy_truncated(&mut e.source, source);
        copy_truncated(&mut e.text, text);
        e
    }
    /// The source as text.
    pub fn source_str(&self) -> &str {
        padded_str(&self.source)
    }
    /// The message as text.
    pub fn text_str(&self) -> &str {
        padded_str(&self.text)
    }
}

fn copy_truncated(dst: &mut [u8], s: &str) {
    let mut n = s.len().min(dst.len());
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    dst[..n].copy_from_slice(&s.as_bytes()[..n]);
}

fn padded_str(b: &[u8]) -> &str {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    // Invalid UTF-8 (a corrupt or foreign sample) shows as the valid prefix, never a panic.
    match std::str::from_utf8(&b[..end]) {
        Ok(s) => s,
        Err(e) => std::str::from_utf8(&b[..e.valid_up_to()]).unwrap_or(""),
    }
}

/// Counts samples lost between consecutive sequence numbers, per publisher: a topic can have more
/// than one (a restarted process whose predecessor is not cleaned yet, a test injector), each with
/// its own numbering. Four fixed slots, no allocation; a sequence number that goes backwards (a
/// publisher that restarted) starts over without counting a gap.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SeqGaps {
    slots: [Option<(u128, u64)>; 4],
    next: usize,
    gaps: u64,
}

impl SeqGaps {
    /// Note a sample `seq` from publisher `publisher` (iceoryx2's unique publisher id).
    #[inline]
    pub fn saw(&mut self, publisher: u128, seq: u64) {
        for slot in self.slots.iter_mut().flatten() {
            if slot.0 == publisher {
                // (saturating: a publisher at seq u64::MAX must not overflow the count)
                self.gaps = self.gaps.saturating_add(seq.saturating_sub(slot.1.saturating_add(1)));
                slot.1 = seq;
                return;
            }
        }
        self.slots[self.next] = Some((publisher, seq));
        self.next = (self.next + 1) % self.slots.len();
    }
    /// Samples lost so far.
    pub fn gaps(&self) -> u64 {
        self.gaps
    }
}

/// Validation of values that cross a process boundary: a receiver never acts on a sample that
/// fails it (NaN, infinities, or physically absurd magnitudes).
pub trait SampleCheck {
    /// True if every value is finite and inside its plausible range.
    fn is_plausible(&self) -> bool;
}

/// Magnitudes beyond which a sample is rejected as corrupt, whatever the config.
pub mod plausible {
    /// |tau| [Nm].
    pub const TORQUE_NM: f64 = 1e6;
    /// |angle| [rad] (motor side: n times the link's range).
    pub const ANGLE_RAD: f64 = 1e6;
    /// |velocity| [rad/s].
    pub const VELOCITY_RAD_S: f64 = 1e6;
}

impl SampleCheck for JointSensorSample {
    fn is_plausible(&self) -> bool {
        use plausible::*;
        self.sim_time_s.is_finite()
            && self.tau_nm.abs() <= TORQUE_NM
            && self.motor_angle_rad.abs() <= ANGLE_RAD
            && self.link_angle_rad.abs() <= ANGLE_RAD
            && self.motor_velocity_rad_s.abs() <= VELOCITY_RAD_S
            && self.link_velocity_rad_s.abs() <= VELOCITY_RAD_S
    }
}

impl SampleCheck for MotorCommand {
    fn is_plausible(&self) -> bool {
        // `abs() <= x` is false for NaN.
        self.tau_m_nm.abs() <= plausible::TORQUE_NM
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::prelude::ZeroCopySend;
    use std::mem::{align_of, size_of};

    fn name<T: ZeroCopySend>() -> &'static str {
        // SAFETY: type_name only returns the string given to the derive.
        unsafe { <T as ZeroCopySend>::type_name() }
    }

    #[test]
    fn layouts_are_pinned() {
        assert_eq!((size_of::<JointSensorSample>(), align_of::<JointSensorSample>()), (72, 8));
        assert_eq!((size_of::<MotorCommand>(), align_of::<MotorCommand>()), (48, 8));
        assert_eq!((size_of::<ControllerState>(), align_of::<ControllerState>()), (112, 8));
        assert_eq!((size_of::<PlantTruth>(), align_of::<PlantTruth>()), (112, 8));
        assert_eq!((size_of::<TimingSummary>(), align_of::<TimingSummary>()), (80, 8));
    }

    #[test]
    fn type_names_are_stable_and_versioned() {
        assert_eq!(name::<JointSensorSample>(), "flexjoint::JointSensorSample_v1");
        assert_eq!(name::<MotorCommand>(), "flexjoint::MotorCommand_v1");
        assert_eq!(name::<ControllerState>(), "flexjoint::ControllerState_v1");
        assert_eq!(name::<PlantTruth>(), "flexjoint::PlantTruth_v1");
        assert_eq!(name::<TimingSummary>(), "flexjoint::TimingSummary_v1");
        assert_eq!(name::<LogEvent>(), "flexjoint::LogEvent_v1");
    }

    #[test]
    fn field_offsets_match_the_documented_order() {
        assert_eq!(std::mem::offset_of!(JointSensorSample, tau_nm), 24);
        assert_eq!(std::mem::offset_of!(JointSensorSample, status), 64);
        assert_eq!(std::mem::offset_of!(MotorCommand, tau_m_nm), 24);
        assert_eq!(std::mem::offset_of!(ControllerState, tau_m_nm), 80);
    }

    #[test]
    fn gaps_are_counted_per_publisher() {
        let mut g = SeqGaps::default();
        for (p, seq) in [(1, 0), (1, 1), (2, 7), (1, 2), (2, 8), (1, 5), (2, 9)] {
            g.saw(p, seq);
        }
        assert_eq!(g.gaps(), 2, "1: 2 -> 5 lost 3 and 4; 2 interleaved without gaps");
        g.saw(1, 0); // restarted publisher
        g.saw(1, 1);
        assert_eq!(g.gaps(), 2);
        // The end of the sequence space: no overflow panic, no bogus gap count.
        g.saw(3, u64::MAX - 1);
        g.saw(3, u64::MAX);
        g.saw(3, u64::MAX);
        g.saw(3, 0);
        assert_eq!(g.gaps(), 2);
    }

    #[test]
    fn log_event_text_is_truncated_at_a_char_boundary() {
        let e = LogEvent::new(1, 2, log_level::WARNING, "controller", &"é".repeat(200));
        assert_eq!(e.source_str(), "controller");
        assert!(e.text_str().len() <= LOG_TEXT_LEN && e.text_str().chars().all(|c| c == 'é'));
        assert_eq!(e.text_str().len(), 232);
        let mut bad = e;
        bad.text[0] = 0xff;
        assert_eq!(bad.text_str(), "");
    }

    #[test]
    fn implausible_samples_are_rejected() {
        let ok = JointSensorSample::default();
        assert!(ok.is_plausible());
        for bad in [
            JointSensorSample { tau_nm: f64::NAN, ..ok },
            JointSensorSample { link_angle_rad: f64::INFINITY, ..ok },
            JointSensorSample { motor_velocity_rad_s: -1e9, ..ok },
            JointSensorSample { sim_time_s: f64::NAN, ..ok },
        ] {
            assert!(!bad.is_plausible(), "{bad:?}");
        }
        assert!(MotorCommand::default().is_plausible());
        assert!(!MotorCommand { tau_m_nm: f64::NAN, ..Default::default() }.is_plausible());
        assert!(!MotorCommand { tau_m_nm: f64::NEG_INFINITY, ..Default::default() }.is_plausible());
    }
}
