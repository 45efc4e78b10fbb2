//! Live tuning: the parameters a running controller accepts, named after their config keys, and
//! how a change is validated — exactly as the config loader validates a file.
//!
//! Why by config key: a user tunes in the same words as in `config/paper.toml` or an arm's preset,
//! and a change is checked by [`Config::validate`] on the whole config with the one value
//! replaced, so a value that a config file could not hold cannot be set live either (NaN, out of
//! range, a mode that does not exist). The controller's companion thread does this check (it
//! allocates); the loop only swaps in the controllers built from the accepted config, at a cycle
//! boundary.
//!
//! Two kinds of key, for any number of joints:
//! - of the whole controller: `controller.kp`, `controller.kd_s`, `controller.mode`,
//!   `controller.q_filter_time_constant_s`, `scenario.step_nm`. For the paper's joint they are its
//!   gains; for an arm `controller.kp` is the gain of every joint without its own;
//! - of one joint of an arm (`[[arm.joint]]` in file order, from 1): `arm.joint[3].kp`,
//!   `arm.joint[3].kd_s`, `arm.joint[3].q_filter_time_constant_s` — the key a config file writes
//!   in the joint's table, and the one its errors name. Setting it gives that joint its own value.

use crate::config::{Config, ConfigError, ControlMode};
pub use crate::samples::ParamValue;
use crate::samples::{ParameterState, param_key};

/// A refused change, naming the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// Not a tunable parameter.
    #[error("`{0}` is not a live-tunable parameter (tunable: {list}; per joint of an arm: {joint})", list = TUNABLE.iter().filter(|t| !t.per_joint).map(|t| t.key).collect::<Vec<_>>().join(", "), joint = TUNABLE.iter().filter(|t| t.per_joint).map(|t| format!("arm.joint[i].{}", t.key)).collect::<Vec<_>>().join(", "))]
    UnknownKey(String),
    /// A per-joint key of a joint the run does not have.
    #[error("`{key}` names joint {joint}, but {what}")]
    NoSuchJoint {
        /// The key as given.
        key: String,
        /// Its joint, as written (1-based).
        joint: usize,
        /// What the run has, in words.
        what: String,
    },
    /// A number where text is expected, or the other way round.
    #[error("`{key}` takes {expected}, not {got}")]
    WrongType {
        /// The key.
        key: String,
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

/// One tunable parameter (of the controller, or of every joint of an arm).
#[derive(Debug, Clone, Copy)]
pub struct Tunable {
    /// Its config key (`controller.kp`), or for a per-joint one the key inside the joint's table
    /// (`kp`, written `arm.joint[i].kp`).
    pub key: &'static str,
    /// Its code in [`crate::samples::ParameterState::key`].
    pub code: u64,
    /// Unit, for people.
    pub unit: &'static str,
    /// One per joint of an arm (`arm.joint[i].<key>`).
    pub per_joint: bool,
    get: fn(&Config, usize) -> ParamValue,
    set: fn(&mut Config, usize, &ParamValue) -> Result<(), ParamError>,
    in_state: fn(&ParameterState, usize) -> ParamValue,
}

/// A tunable of one run: the parameter and, for a per-joint one, its joint (0-based).
#[derive(Debug, Clone, Copy)]
pub struct ParamKey {
    /// The parameter.
    pub tunable: &'static Tunable,
    /// Its joint (0-based), for a per-joint parameter.
    pub joint: Option<usize>,
}

impl PartialEq for ParamKey {
    fn eq(&self, other: &Self) -> bool {
        self.tunable.code == other.tunable.code && self.joint == other.joint
    }
}

impl std::fmt::Display for ParamKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.joint {
            Some(i) => write!(f, "arm.joint[{}].{}", i + 1, self.tunable.key),
            None => f.write_str(self.tunable.key),
        }
    }
}

impl ParamKey {
    /// Its value in `cfg` (a joint's: the value it runs with, its own or `[controller]`'s).
    pub fn get(&self, cfg: &Config) -> ParamValue {
        (self.tunable.get)(cfg, self.joint.unwrap_or(0))
    }
    /// Its value in a published [`ParameterState`].
    pub fn in_state(&self, s: &ParameterState) -> ParamValue {
        (self.tunable.in_state)(s, self.joint.unwrap_or(0))
    }
    /// The joint in [`ParameterState::joint`]: 1 ..= N, 0 for a key of the whole controller.
    pub fn state_joint(&self) -> u64 {
        self.joint.map_or(0, |i| i as u64 + 1)
    }
    /// Whether it takes a number (else text: `controller.mode`).
    pub fn is_numeric(&self) -> bool {
        matches!(self.tunable.get(&Config::default(), 0), ParamValue::Number(_))
    }
}

impl Tunable {
    fn get(&self, cfg: &Config, joint: usize) -> ParamValue {
        (self.get)(cfg, joint)
    }
}

fn mode_name(code: u64) -> ParamValue {
    ParamValue::Text(ControlMode::from_code(code).map_or("?", ControlMode::as_str).to_owned())
}

fn number(key: &'static str, v: &ParamValue) -> Result<f64, ParamError> {
    match v {
        ParamValue::Number(x) => Ok(*x),
        ParamValue::Text(t) => {
            Err(ParamError::WrongType { key: key.to_owned(), expected: "a number", got: format!("text {t:?}") })
        }
    }
}

macro_rules! numeric {
    ($key:literal, $code:expr, $unit:literal, $state_field:ident, $($field:ident).+) => {
        Tunable {
            key: $key,
            code: $code,
            unit: $unit,
            per_joint: false,
            in_state: |s, _| ParamValue::Number(s.$state_field),
            get: |c, _| ParamValue::Number(c.$($field).+),
            set: |c, _, v| {
                c.$($field).+ = number($key, v)?;
                Ok(())
            },
        }
    };
}

/// A per-joint gain: `arm.joint[i].$field`, defaulting to `controller.$field`.
macro_rules! per_joint {
    ($key:literal, $code:expr, $unit:literal, $state_field:ident, $field:ident) => {
        Tunable {
            key: $key,
            code: $code,
            unit: $unit,
            per_joint: true,
            in_state: |s, i| ParamValue::Number(s.$state_field[i.min(crate::samples::MAX_JOINTS - 1)]),
            get: |c, i| match c.arm_joints().get(i) {
                Some(j) => ParamValue::Number(j.$field.unwrap_or(c.controller.$field)),
                None => ParamValue::Number(c.controller.$field),
            },
            set: |c, i, v| {
                let x = number(concat!("arm.joint[i].", $key), v)?;
                if let Some(j) = c.arm_joints_mut().get_mut(i) {
                    j.$field = Some(x);
                }
                Ok(())
            },
        }
    };
}

/// Every live-tunable parameter: those of the whole controller, then the per-joint ones.
pub const TUNABLE: &[Tunable] = &[
    numeric!("controller.kp", param_key::KEY_KP, "-", kp, controller.kp),
    numeric!("controller.kd_s", param_key::KEY_KD_S, "s", kd_s, controller.kd_s),
    Tunable {
        key: "controller.mode",
        code: param_key::KEY_MODE,
        unit: "pd | pd+dob | pd+dob+ff",
        per_joint: false,
        in_state: |s, _| mode_name(s.mode),
        get: |c, _| ParamValue::Text(c.controller.mode.as_str().to_owned()),
        set: |c, _, v| match v {
            ParamValue::Text(t) => {
                c.controller.mode = ControlMode::parse(t).ok_or_else(|| {
                    ParamError::Invalid(format!(
                        "invalid value for `controller.mode`: {t:?} (allowed: \"pd\", \"pd+dob\", \"pd+dob+ff\")"
                    ))
                })?;
                Ok(())
            }
            ParamValue::Number(x) => Err(ParamError::WrongType {
                key: "controller.mode".to_owned(),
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
    per_joint!("kp", param_key::KEY_JOINT_KP, "-", joint_kp, kp),
    per_joint!("kd_s", param_key::KEY_JOINT_KD_S, "s", joint_kd_s, kd_s),
    per_joint!(
        "q_filter_time_constant_s",
        param_key::KEY_JOINT_Q_FILTER_TIME_CONSTANT_S,
        "s",
        joint_q_filter_time_constant_s,
        q_filter_time_constant_s
    ),
];

/// Every tunable of `cfg`'s run, in order: the controller's, then each arm joint's.
pub fn tunables(cfg: &Config) -> Vec<ParamKey> {
    let mut keys: Vec<ParamKey> =
        TUNABLE.iter().filter(|t| !t.per_joint).map(|t| ParamKey { tunable: t, joint: None }).collect();
    for i in 0..cfg.arm_joints().len() {
        keys.extend(TUNABLE.iter().filter(|t| t.per_joint).map(|t| ParamKey { tunable: t, joint: Some(i) }));
    }
    keys
}

/// The tunable a key names, by its spelling alone (`arm.joint[i].<key>`: joint i, 1-based as
/// written, 0-based in the result); whether the run has that joint is [`tunable`]'s question.
pub fn parse(key: &str) -> Result<ParamKey, ParamError> {
    let unknown = || ParamError::UnknownKey(key.to_owned());
    if let Some(rest) = key.strip_prefix("arm.joint[") {
        let (index, field) = rest.split_once("].").ok_or_else(unknown)?;
        let t = TUNABLE.iter().find(|t| t.per_joint && t.key == field).ok_or_else(unknown)?;
        let joint: usize = index.parse().map_err(|_| unknown())?;
        return Ok(ParamKey { tunable: t, joint: Some(joint.wrapping_sub(1)) });
    }
    TUNABLE
        .iter()
        .find(|t| !t.per_joint && t.key == key)
        .map(|t| ParamKey { tunable: t, joint: None })
        .ok_or_else(unknown)
}

/// The tunable named `key` in `cfg`'s run (`arm.joint[i].kp` only for a joint the arm has).
pub fn tunable(cfg: &Config, key: &str) -> Result<ParamKey, ParamError> {
    let k = parse(key)?;
    if let Some(i) = k.joint {
        let (joint, field) = (i.wrapping_add(1), k.tunable.key);
        let n = cfg.arm_joints().len();
        if n == 0 {
            return Err(ParamError::NoSuchJoint {
                key: key.to_owned(),
                joint,
                what: format!("this run has no [arm] (its one joint's gain is `controller.{field}`)"),
            });
        }
        if !(1..=n).contains(&joint) {
            return Err(ParamError::NoSuchJoint {
                key: key.to_owned(),
                joint,
                what: format!("the arm has {n} joints (arm.joint[1] ..= arm.joint[{n}])"),
            });
        }
    }
    Ok(k)
}

/// `cfg` with `key` set to `value`, validated as a config file would be.
pub fn with_change(cfg: &Config, key: &str, value: &ParamValue) -> Result<(Config, ParamKey), ParamError> {
    let k = tunable(cfg, key)?;
    let mut candidate = cfg.clone();
    (k.tunable.set)(&mut candidate, k.joint.unwrap_or(0), value).map_err(|e| match e {
        ParamError::WrongType { expected, got, .. } => ParamError::WrongType { key: key.to_owned(), expected, got },
        other => other,
    })?;
    candidate.validate()?;
    Ok((candidate, k))
}

/// The [`ParameterState`] of `cfg` (status, request and cycle fields left 0): every value in force.
pub fn state_of(cfg: &Config) -> ParameterState {
    let c = &cfg.controller;
    let n = cfg.joint_count();
    let mut s = ParameterState {
        kp: c.kp,
        kd_s: c.kd_s,
        mode: c.mode.code(),
        q_filter_time_constant_s: c.q_filter_time_constant_s,
        step_nm: cfg.scenario.step_nm,
        joint_count: n as u64,
        ..Default::default()
    };
    for t in TUNABLE.iter().filter(|t| t.per_joint) {
        for i in 0..n.min(crate::samples::MAX_JOINTS) {
            let ParamValue::Number(v) = t.get(cfg, i) else { continue };
            match t.code {
                param_key::KEY_JOINT_KP => s.joint_kp[i] = v,
                param_key::KEY_JOINT_KD_S => s.joint_kd_s[i] = v,
                _ => s.joint_q_filter_time_constant_s[i] = v,
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_link() -> Config {
        let text =
            std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/two-link.toml"))
                .unwrap();
        Config::from_toml_str(&text, "two-link").unwrap()
    }

    #[test]
    fn a_valid_change_is_applied_to_a_copy() {
        let cfg = Config::default();
        let (c, k) = with_change(&cfg, "controller.kp", &ParamValue::Number(3.5)).unwrap();
        assert_eq!((c.controller.kp, k.tunable.code), (3.5, param_key::KEY_KP));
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
            ("arm.joint[1].kp", ParamValue::Number(1.0)),
        ] {
            let e = with_change(&cfg, key, &value).unwrap_err().to_string();
            assert!(e.contains(key), "{key} = {value}: {e}");
        }
    }

    #[test]
    fn a_joints_gain_is_its_own_key_and_changes_only_that_joint() {
        let cfg = two_link();
        let (c, k) = with_change(&cfg, "arm.joint[2].kp", &ParamValue::Number(0.7)).unwrap();
        assert_eq!((k.to_string(), k.joint, k.state_joint()), ("arm.joint[2].kp".to_owned(), Some(1), 2));
        let arm = c.arm.as_ref().unwrap();
        assert_eq!(arm.joints[1].kp, Some(0.7));
        assert_eq!(arm.joints[0].kp, cfg.arm.as_ref().unwrap().joints[0].kp, "joint 1 untouched");
        let s = state_of(&c);
        assert_eq!((s.joint_count, s.joint_kp[1]), (2, 0.7));
        assert_eq!(k.in_state(&s), ParamValue::Number(0.7));
        // A joint the arm does not have, a bad value: refused, naming the key.
        for (key, v, says) in [
            ("arm.joint[3].kp", 1.0, "the arm has 2 joints (arm.joint[1] ..= arm.joint[2])"),
            ("arm.joint[0].kp", 1.0, "the arm has 2 joints"),
            ("arm.joint[2].kp", -1.0, "arm.joint[2].kp"),
            ("arm.joint[2].kd_s", f64::NAN, "arm.joint[2].kd_s"),
            ("arm.joint[2].q_filter_time_constant_s", 1e-6, "arm.joint[2].q_filter_time_constant_s"),
        ] {
            let e = with_change(&cfg, key, &ParamValue::Number(v)).unwrap_err().to_string();
            assert!(e.contains(key) && e.contains(says), "{key} = {v}: {e}");
        }
        for bad in ["arm.joint[x].kp", "arm.joint[1].gear_ratio", "arm.joint[1]kp"] {
            assert!(matches!(tunable(&cfg, bad), Err(ParamError::UnknownKey(_))), "{bad}");
        }
        // The list of a run: the controller's keys, then three per joint.
        let names: Vec<String> = tunables(&cfg).iter().map(|k| k.to_string()).collect();
        assert_eq!(names.len(), 5 + 3 * 2);
        assert!(names.contains(&"arm.joint[2].q_filter_time_constant_s".to_owned()), "{names:?}");
        assert_eq!(tunables(&Config::default()).len(), 5, "the paper's joint: the controller's keys");
    }

    #[test]
    fn every_tunable_reads_back_what_it_sets_in_the_config_and_the_state() {
        for cfg in [Config::default(), two_link()] {
            for k in tunables(&cfg) {
                let v = k.get(&cfg);
                let (c, _) = with_change(&cfg, &k.to_string(), &v).unwrap();
                assert_eq!(k.get(&c), v, "{k}");
                assert_eq!(k.in_state(&state_of(&c)), v, "{k}");
            }
        }
    }
}
