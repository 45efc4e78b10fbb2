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

/// CPU indices a Linux affinity mask can hold.
pub(super) const CPU_SETSIZE: usize = 1024;

/// `v` is a CPU index below `cpus` ([`CPU_SETSIZE`] at load, the CPUs online when the stack starts).
pub(super) fn cpu(key: &'static str, v: usize, cpus: usize) -> Result<(), ConfigError> {
    let on = if cpus == CPU_SETSIZE { "CPU_SETSIZE" } else { "CPUs online on this machine" };
    if v < cpus { Ok(()) } else { Err(invalid(key, v, &format!("0 ..= {} ({on})", cpus - 1))) }
}
