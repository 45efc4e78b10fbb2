//! `[controller]`: the torque controller (PD, DOB, feedforward) and its enums.
//!
//! Why here: the mode, discretisation and torque-rate source are defined once, for the config, the
//! command line and the wire samples alike; with `[arm]` this table gives the settings every joint
//! shares and the defaults of the per-joint gains.

use super::ConfigError;
use super::check::{non_negative, positive, range};
use serde::{Deserialize, Serialize};
use std::fmt;

/// Which control law runs. The one definition of the mode: its config and command-line names
/// (serde and, with the `clap` feature, `clap::ValueEnum`) and its wire code in
/// [`MotorCommand::mode`](crate::samples::MotorCommand::mode) ([`Self::code`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum ControlMode {
    /// PD only, eq. (11): u = Kp (tau_d - tau) + Kd (tau_d' - tau').
    #[serde(rename = "pd")]
    #[cfg_attr(feature = "clap", value(name = "pd"))]
    Pd,
    /// PD with the disturbance observer of Fig. 4: tau_m = u - d_hat.
    #[serde(rename = "pd+dob")]
    #[cfg_attr(feature = "clap", value(name = "pd+dob"))]
    PdDob,
    /// PD + DOB + nominal-plant inverse feedforward (an tau_d + tau_d'')/b (not in the paper).
    #[serde(rename = "pd+dob+ff")]
    #[cfg_attr(feature = "clap", value(name = "pd+dob+ff"))]
    PdDobFf,
}

impl ControlMode {
    /// Every mode.
    pub const ALL: [ControlMode; 3] = [ControlMode::Pd, ControlMode::PdDob, ControlMode::PdDobFf];
    /// The name used in the config and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            ControlMode::Pd => "pd",
            ControlMode::PdDob => "pd+dob",
            ControlMode::PdDobFf => "pd+dob+ff",
        }
    }
    /// Parse the config/CLI name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.as_str() == s)
    }
    /// Whether the disturbance observer is in the loop.
    pub fn uses_dob(self) -> bool {
        !matches!(self, ControlMode::Pd)
    }
    /// Its code in the wire samples' `mode` field (the `control_mode` constants of the schema).
    pub fn code(self) -> u64 {
        use crate::samples::control_mode::*;
        match self {
            ControlMode::Pd => MODE_PD,
            ControlMode::PdDob => MODE_PD_DOB,
            ControlMode::PdDobFf => MODE_PD_DOB_FF,
        }
    }
    /// The mode of a wire code; None for a code no mode has.
    pub fn from_code(code: u64) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.code() == code)
    }
}

impl fmt::Display for ControlMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How the continuous DOB filter is turned into a discrete one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Discretisation {
    /// Zero-order hold (exact for held inputs; matrix exponential). Q stays strictly proper, so
    /// tau_m = u - d_hat has no algebraic loop.
    Zoh,
    /// Tustin (bilinear). Gives Q a direct feedthrough; the loop tau_m = u - d_hat is solved exactly.
    Tustin,
}

/// Where the controller's tau' comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TorqueRateSource {
    /// ks (theta_m'/n - q') from the encoder velocities: no lag.
    Encoders,
    /// A first-order low-pass filtered backward difference of the torque sensor signal.
    FilteredDifference,
}

/// The torque controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerParams {
    /// Control law: "pd", "pd+dob" or "pd+dob+ff".
    pub mode: ControlMode,
    /// Kp, proportional gain [Nm of motor torque per Nm of joint-torque error]. Not in the paper.
    pub kp: f64,
    /// Kd, derivative gain [s]. Not in the paper; Kd = 0 is unstable at 1 kHz.
    pub kd_s: f64,
    /// Jn, the DOB's nominal link inertia [kg m^2] (Table 1: 0.2, a 10 % error on Jl).
    pub nominal_link_inertia_kgm2: f64,
    /// fc, time constant of the Q31 filter, eq. (10) [s].
    pub q_filter_time_constant_s: f64,
    /// "zoh" or "tustin".
    pub discretisation: Discretisation,
    /// "encoders" or "filtered_difference".
    pub torque_rate_source: TorqueRateSource,
    /// Cut-off of the tau' low-pass when `torque_rate_source = "filtered_difference"` [Hz].
    pub torque_rate_filter_hz: f64,
    /// Saturation of the commanded motor torque [Nm].
    pub motor_torque_limit_nm: f64,
    /// Stale-sensor bound [s]: in real-time mode, with no new sensor sample for this long the
    /// controller commands zero torque (flagged) every cycle; after 1 s it ends with an error.
    pub sensor_timeout_s: f64,
    /// The smallest delay margin gains may leave the torque loop [s]: a controller refuses to
    /// start with gains whose linearised loop (`flexjoint analyze`) is unstable or loses stability
    /// below this loop delay, and refuses a live change that would (against this floor or the loop
    /// delay measured so far, whichever is larger). 0 ..= 100 periods; 0 checks stability alone.
    pub min_delay_margin_s: f64,
}

/// Default of `controller.min_delay_margin_s` [s]: above the loop delay a 1 kHz loop of this stack
/// has by design at the median (the controller's 0.125 ms phase, its cycle and the hand-off:
/// 0.15-0.18 ms, BENCHMARKS.md), below the thinnest shipped loop (the Panda's wrist, joint 7: a
/// 411 µs margin, docs/ARM.md §10). The tail of the measured delay is what a live change is held to.
pub const DEFAULT_MIN_DELAY_MARGIN_S: f64 = 0.2e-3;

impl Default for ControllerParams {
    fn default() -> Self {
        Self {
            mode: ControlMode::PdDob,
            kp: 1.0,
            kd_s: 0.005,
            nominal_link_inertia_kgm2: 0.2,
            q_filter_time_constant_s: 0.01,
            discretisation: Discretisation::Zoh,
            torque_rate_source: TorqueRateSource::Encoders,
            torque_rate_filter_hz: 150.0,
            motor_torque_limit_nm: 200.0,
            sensor_timeout_s: 0.005,
            min_delay_margin_s: DEFAULT_MIN_DELAY_MARGIN_S,
        }
    }
}

impl ControllerParams {
    /// Every value of `[controller]`, against the control period `period_s` (`timing.period_s`,
    /// already validated): gains non-negative, Q31's time constant one period ..= 10 s, the tau'
    /// filter below Nyquist, the stale-sensor bound 2 periods ..= 1 s.
    pub(super) fn validate(&self, period_s: f64) -> Result<(), ConfigError> {
        non_negative("controller.kp", self.kp)?;
        non_negative("controller.kd_s", self.kd_s)?;
        positive("controller.nominal_link_inertia_kgm2", self.nominal_link_inertia_kgm2)?;
        // fc must be resolvable at the sampling rate: below one period the DOB's poles at -1/fc lie
        // beyond Nyquist and the discrete filter no longer approximates Q31.
        range(
            "controller.q_filter_time_constant_s",
            self.q_filter_time_constant_s,
            period_s,
            10.0,
            &format!("timing.period_s ({period_s} s) ..= 10 s"),
        )?;
        range(
            "controller.torque_rate_filter_hz",
            self.torque_rate_filter_hz,
            0.1,
            0.5 / period_s,
            &format!("0.1 Hz ..= Nyquist ({} Hz)", 0.5 / period_s),
        )?;
        positive("controller.motor_torque_limit_nm", self.motor_torque_limit_nm)?;
        let hi = super::check::MAX_MOTOR_TORQUE_NM;
        range("controller.motor_torque_limit_nm", self.motor_torque_limit_nm, 0.0, hi, &format!("> 0 ..= {hi}"))?;
        range(
            "controller.sensor_timeout_s",
            self.sensor_timeout_s,
            2.0 * period_s,
            1.0,
            &format!("2 periods ({} s) ..= 1 s", 2.0 * period_s),
        )?;
        // The stability rule scans loop delays up to it, one state per period of delay.
        range(
            "controller.min_delay_margin_s",
            self.min_delay_margin_s,
            0.0,
            100.0 * period_s,
            &format!("0 ..= 100 periods ({} s)", 100.0 * period_s),
        )
    }
}
