//! [`ConfigError`]: what loading a config can fail with.
//!
//! Why one type for every section: a user gets the same kind of message (the dotted key, the value
//! as written, the allowed range) whatever section the bad value is in, and callers (the CLI's exit
//! code 2, live tuning's refusals) handle one error.

use super::check::invalid;
use flexjoint_msgs::instance::InstanceNameError;

/// A config that could not be read or is invalid. Every variant says which key is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML is malformed, has an unknown key or a value of the wrong type.
    #[error("{origin}: {message}")]
    Parse {
        /// File name or "<string>".
        origin: String,
        /// The parser's message (names the key and its line).
        message: String,
    },
    /// A value is outside its allowed range.
    #[error("invalid value for `{key}`: {value} (allowed: {allowed})")]
    Invalid {
        /// Dotted key, e.g. `joint.stiffness_nm_per_rad`.
        key: &'static str,
        /// The offending value, as written.
        value: String,
        /// The allowed range, in words.
        allowed: String,
    },
    /// A value of one `[[arm.joint]]` table is outside its allowed range.
    #[error("invalid value for `arm.joint[{joint}].{field}`: {value} (allowed: {allowed})")]
    InvalidArmJoint {
        /// Which table: 1 ..= N, in file order (the i of the CSV's `q{i}_rad`).
        joint: usize,
        /// The key inside the table, e.g. `gear_ratio`.
        field: &'static str,
        /// The offending value, as written.
        value: String,
        /// The allowed range, in words.
        allowed: String,
    },
}

impl From<InstanceNameError> for ConfigError {
    fn from(e: InstanceNameError) -> Self {
        invalid("instance", format!("{:?}", e.value), flexjoint_msgs::instance::ALLOWED)
    }
}

impl ConfigError {
    /// The dotted key an [`ConfigError::Invalid`] or [`ConfigError::InvalidArmJoint`] names
    /// (`arm.joint[2].gear_ratio`); None for read and parse errors.
    pub fn key(&self) -> Option<String> {
        match self {
            ConfigError::Invalid { key, .. } => Some((*key).to_owned()),
            ConfigError::InvalidArmJoint { joint, field, .. } => Some(format!("arm.joint[{joint}].{field}")),
            _ => None,
        }
    }
}
