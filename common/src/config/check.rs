//! The small checks every section's validation is made of.
//!
//! Why shared: every refused value is reported the same way, as a [`ConfigError::Invalid`] naming
//! the dotted key, the value as written and the allowed range in words, whichever section it is in.

use super::ConfigError;
use std::fmt;

/// A [`ConfigError::Invalid`] for `key`.
pub(super) fn invalid(key: &'static str, value: impl fmt::Display, allowed: &str) -> ConfigError {
    ConfigError::Invalid { key, value: value.to_string(), allowed: allowed.to_owned() }
}

/// `v` is a finite number.
pub(super) fn finite(key: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() { Ok(()) } else { Err(invalid(key, v, "a finite number")) }
}

/// `v` is a finite number > 0.
pub(super) fn positive(key: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(invalid(key, v, "a finite number > 0")) }
}

/// `v` is a finite number >= 0.
pub(super) fn non_negative(key: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 { Ok(()) } else { Err(invalid(key, v, "a finite number >= 0")) }
}

/// `v` is a finite number in `lo ..= hi` (`allowed`: the range in words).
pub(super) fn range(key: &'static str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi { Ok(()) } else { Err(invalid(key, v, allowed)) }
}

/// Gear ratios of physical sense: a direct drive (1) up to ten times the largest harmonic drives
/// and gearheads in use (~1000); beyond it a typo (issue #25: `gear_ratio = 1e9` passed).
pub(super) const GEAR_RATIO_RANGE: (f64, f64) = (1.0, 1e4);
/// The largest safety limit on a link angle [rad] (~16 turns): a limit that never trips is no
/// limit (issue #25: `link_angle_limit_rad = 1e300` ran with no safety stop at all).
pub(super) const MAX_LINK_ANGLE_LIMIT_RAD: f64 = 100.0;
/// The largest safety limit on a link velocity [rad/s] (~10 000 rpm).
pub(super) const MAX_LINK_VELOCITY_LIMIT_RAD_S: f64 = 1000.0;
/// The largest motor torque limit [Nm].
pub(super) const MAX_MOTOR_TORQUE_NM: f64 = 1e5;

/// CPU indices a Linux affinity mask can hold.
pub(super) const CPU_SETSIZE: usize = 1024;

/// `v` is a CPU index below `cpus` ([`CPU_SETSIZE`] at load, the CPUs online when the stack starts).
pub(super) fn cpu(key: &'static str, v: usize, cpus: usize) -> Result<(), ConfigError> {
    let on = if cpus == CPU_SETSIZE { "CPU_SETSIZE" } else { "CPUs online on this machine" };
    if v < cpus { Ok(()) } else { Err(invalid(key, v, &format!("0 ..= {} ({on})", cpus - 1))) }
}
