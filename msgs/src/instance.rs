//! Instance names: the namespace of one run.
//!
//! Why these rules: an instance name becomes the file-name prefix of every shared-memory segment
//! of the run (`fj_<name>.`, and no name contains the '.', so no instance's prefix is a prefix of
//! another's) and a command-line argument of the processes `launch` starts, so no leading '-' (it
//! would be read as an option). Whoever holds an [`InstanceName`] (the config, `--instance`, the
//! iceoryx2 namespace, a driver) needs no further check.

use std::fmt;

/// Default instance name.
pub const DEFAULT_INSTANCE: &str = "flexjoint";

/// What an instance name may be, in words (every refusal says it).
pub const ALLOWED: &str = "1 ..= 32 characters of [A-Za-z0-9_-], starting with a letter or digit";

/// A name that breaks the rules.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid value for `instance`: {value:?} (allowed: {ALLOWED})")]
pub struct InstanceNameError {
    /// The name as given.
    pub value: String,
}

/// An instance name, validated once, where it is made: `[A-Za-z0-9_-]`, 1..=32 characters,
/// starting with a letter or digit.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct InstanceName(String);

impl InstanceName {
    /// Check `name` against the rules.
    pub fn new(name: &str) -> Result<Self, InstanceNameError> {
        let ok = (1..=32).contains(&name.len())
            && name.as_bytes()[0].is_ascii_alphanumeric()
            && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok { Ok(Self(name.to_owned())) } else { Err(InstanceNameError { value: name.to_owned() }) }
    }
    /// The name.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl Default for InstanceName {
    fn default() -> Self {
        Self(DEFAULT_INSTANCE.to_owned())
    }
}

impl std::ops::Deref for InstanceName {
    type Target = str;
    fn deref(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for InstanceName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl TryFrom<String> for InstanceName {
    type Error = InstanceNameError;
    fn try_from(s: String) -> Result<Self, InstanceNameError> {
        Self::new(&s)
    }
}

impl From<InstanceName> for String {
    fn from(n: InstanceName) -> String {
        n.0
    }
}

impl std::str::FromStr for InstanceName {
    type Err = InstanceNameError;
    fn from_str(s: &str) -> Result<Self, InstanceNameError> {
        Self::new(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_rules() {
        for ok in ["ok_name-1", "x", "x-", &"x".repeat(32)] {
            assert!(InstanceName::new(ok).is_ok(), "{ok}");
        }
        for bad in ["", "../etc", "-x", "--help", "_x", "a.b", &"x".repeat(33)] {
            let e = InstanceName::new(bad).unwrap_err().to_string();
            assert!(e.contains("`instance`") && e.contains("[A-Za-z0-9_-]"), "{bad}: {e}");
        }
    }
}
