//! Live tuning: the parameters a running controller accepts, named after their config keys, and
//! how a change is validated — exactly as the config loader validates a file.
//!
//! Why by config key: a user tunes in the same words as in `config/paper.toml`, and a change is
//! checked by [`Config::validate`] on the whole config with the one value replaced, so a value
//! that a config file could not hold cannot be set live either (NaN, out of range, a mode that
//! does not exist). The controller's companion thread does this check (it allocates); the loop
//! only swaps in the controller built from the accepted config, at a cycle boundary.

use crate::config::{Config, ConfigError, ControlMode};
use crate::samples::{ParameterState, param_key};

/// A value as a tool sends it: a number, or text for the enumerations.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    /// A number.
    Number(f64),
    /// Text (`controller.mode`).
    Text(String),
}

impl std::fmt::Display for ParamValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ParamValue::Number(v) => write!(f, "{v}"),
            ParamValue::Text(t) => write!(f, "{t:?}"),
        }
    }
}

impl ParamValue {
    /// From the command line: a number if it parses as one, else text.
    pub fn parse_cli(s: &str) -> Self {
        match s.trim().parse::<f64>() {
            Ok(v) => ParamValue::Number(v),
            Err(_) => ParamValue::Text(s.to_owned()),
        }
    }
}

/// A refused change, naming the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// Not a tunable parameter.
    #[error("`{0}` is not a live-tunable parameter (tunable: {list})", list = TUNABLE.iter().map(|t| t.key).collect::<Vec<_>>().join(", "))]
    UnknownKey(String),
    /// A number where text is expected, or the other way round.
    #[error("`{key}` takes {expected}, not {got}")]
    WrongType {
        /// The key.
        key: &'static str,
        /// What it takes.
        expected: &'static str,
        /// What was sent.
        got: String,
    },
    /// The config loader's own check refused it.
    #[error("{0}")]
    Invalid(String),
}

impl From<ConfigError> for ParamError {
    fn from(e: ConfigError) -> Self {
        ParamError::Invalid(e.to_string())
    }
}

/// One tunable parameter.
#[derive(Debug, Clone, Copy)]
pub struct Tunable {
    /// Its config key.
    pub key: &'static str,
    /// Its code in [`crate::samples::ParameterState::key`].
    pub code: u64,
    /// Unit, for people.
    pub unit: &'static str,
    get: fn(&Config) -> ParamValue,
    set: fn(&mut Config, &ParamValue) -> Result<(), ParamError>,
    in_state: fn(&ParameterState) -> ParamValue,
}

impl Tunable {
    /// Its value in `cfg`.
    pub fn get(&self, cfg: &Config) -> ParamValue {
        (self.get)(cfg)
    }
    /// Its value in a published [`ParameterState`].
    pub fn in_state(&self, s: &ParameterState) -> ParamValue {
        (self.in_state)(s)
    }
}

fn mode_name(code: u64) -> ParamValue {
    ParamValue::Text(ControlMode::from_code(code).map_or("?", ControlMode::as_str).to_owned())
}

fn number(key: &'static str, v: &ParamValue) -> Result<f64, ParamError> {
    match v {
        ParamValue::Number(x) => Ok(*x),
        ParamValue::Text(t) => Err(ParamError::WrongType { key, expected: "a number", got: format!("text {t:?}") }),
    }
}

macro_rules! numeric {
    ($key:literal, $code:expr, $unit:literal, $state_field:ident, $($field:ident).+) => {
        Tunable {
            key: $key,
            code: $code,
            unit: $unit,
            in_state: |s| ParamValue::Number(s.$state_field),
            get: |c| ParamValue::Number(c.$($field).+),
            set: |c, v| {
                c.$($field).+ = number($key, v)?;
                Ok(())
            },
        }
    };
}

/// Every live-tunable parameter.
pub const TUNABLE: &[Tunable] = &[
    numeric!("controller.kp", param_key::KEY_KP, "-", kp, controller.kp),
    numeric!("controller.kd_s", param_key::KEY_KD_S, "s", kd_s, controller.kd_s),
    Tunable {
        key: "controller.mode",
        code: param_key::KEY_MODE,
        unit: "pd | pd+dob | pd+dob+ff",
        in_state: |s| mode_name(s.mode),
        get: |c| ParamValue::Text(c.controller.mode.as_str().to_owned()),
        set: |c, v| match v {
            ParamValue::Text(t) => {
                c.controller.mode = ControlMode::parse(t).ok_or_else(|| {
                    ParamError::Invalid(format!(
                        "invalid value for `controller.mode`: {t:?} (allowed: \"pd\", \"pd+dob\", \"pd+dob+ff\")"
                    ))
                })?;
                Ok(())
            }
            ParamValue::Number(x) => Err(ParamError::WrongType {
                key: "controller.mode",
                expected: "text (\"pd\", \"pd+dob\" or \"pd+dob+ff\")",
                got: format!("the number {x}"),
            }),
        },
    },
    numeric!(
        "controller.q_filter_time_constant_s",
        param_key::KEY_Q_FILTER_TIME_CONSTANT_S,
        "s",
        q_filter_time_constant_s,
        controller.q_filter_time_constant_s
    ),
    numeric!("scenario.step_nm", param_key::KEY_STEP_NM, "Nm", step_nm, scenario.step_nm),
];

/// The tunable named `key`.
pub fn tunable(key: &str) -> Result<&'static Tunable, ParamError> {
    TUNABLE.iter().find(|t| t.key == key).ok_or_else(|| ParamError::UnknownKey(key.to_owned()))
}

/// `cfg` with `key` set to `value`, validated as a config file would be.
pub fn with_change(cfg: &Config, key: &str, value: &ParamValue) -> Result<(Config, &'static Tunable), ParamError> {
    let t = tunable(key)?;
    let mut candidate = cfg.clone();
    (t.set)(&mut candidate, value)?;
    candidate.validate()?;
    Ok((candidate, t))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_valid_change_is_applied_to_a_copy() {
        let cfg = Config::default();
        let (c, t) = with_change(&cfg, "controller.kp", &ParamValue::Number(3.5)).unwrap();
        assert_eq!((c.controller.kp, t.code), (3.5, param_key::KEY_KP));
        assert_eq!(cfg.controller.kp, Config::default().controller.kp, "the original is untouched");
        let (c, _) = with_change(&cfg, "controller.mode", &ParamValue::Text("pd".into())).unwrap();
        assert_eq!(c.controller.mode, ControlMode::Pd);
    }

    #[test]
    fn refusals_name_the_key() {
        let cfg = Config::default();
        for (key, value) in [
            ("controller.kp", ParamValue::Number(f64::NAN)),
            ("controller.kp", ParamValue::Number(-1.0)),
            ("controller.kd_s", ParamValue::Text("fast".into())),
            ("controller.q_filter_time_constant_s", ParamValue::Number(0.0)),
            ("controller.mode", ParamValue::Number(1.0)),
            ("controller.mode", ParamValue::Text("pid".into())),
            ("scenario.step_nm", ParamValue::Number(f64::INFINITY)),
            ("controller.gain", ParamValue::Number(1.0)),
        ] {
            let e = with_change(&cfg, key, &value).unwrap_err().to_string();
            assert!(e.contains(key), "{key} = {value}: {e}");
        }
    }

    #[test]
    fn every_tunable_reads_back_what_it_sets() {
        let cfg = Config::default();
        for t in TUNABLE {
            let v = t.get(&cfg);
            let (c, _) = with_change(&cfg, t.key, &v).unwrap();
            assert_eq!(t.get(&c), v, "{}", t.key);
        }
    }
}
