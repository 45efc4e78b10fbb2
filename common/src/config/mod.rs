//! The one TOML config of the whole stack.
//!
//! Why one file: the plant simulator, the controller, the logger and the launcher must agree on
//! the joint's parameters, the period and the instance name. Each process reads the same file and
//! takes its own sections; nothing is passed on the command line that the file could disagree with
//! (the CLI's `--scenario`, `--mode`, `--duration` flags are applied to the parsed config, once,
//! before anything starts).
//!
//! Defaults are the paper's Table 1 (`Config::default()`, made of each section's `Default`, is the
//! only place they are written; `config/paper.toml` is checked against it by a test). Unknown keys
//! are rejected and every value is validated: a [`ConfigError`] names the key, the value and the
//! allowed range.
//!
//! Resolutions of the paper's gaps live here as documented defaults:
//! - Kp and Kd are not given in the paper: `kp = 1.0`, `kd_s = 0.005` (about 50 deg phase margin and
//!   12 dB gain margin at 1 kHz without delay, see docs/PHYSICS.md).
//! - Where the disturbance enters is ambiguous: `placement = "motor"` (a load torque on the motor in
//!   eq. 2') by default, `"lumped"` adds it to rho of eq. (7) instead.
//!
//! The code follows the file: one module per section, each with its types, its defaults and the
//! checks that concern it alone (`joint`; `plant` with `[disturbance]`; `controller`; `scenario`;
//! `arm`; `timing` with `[realtime]`; `logger`; `zenoh`). [`Config::validate`] runs them in that
//! order and then the checks that need two sections (the arm-only `[scenario]` keys against
//! `[arm]`); bounds counted in control periods take `timing.period_s`, validated first.
//! [`Config::check_host`] asks what only this machine can answer. Every type is re-exported here,
//! at `flexjoint_common::config::*`.

mod accessors;
mod arm;
mod check;
mod controller;
mod error;
mod impedance;
mod joint;
mod logger;
mod plant;
mod scenario;
mod timing;
mod zenoh;

use check::{cpu, invalid, non_negative};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub use arm::{ArmJointParams, ArmParams};
pub use controller::{ControlMode, ControllerParams, Discretisation, TorqueRateSource};
pub use error::ConfigError;
pub use flexjoint_msgs::instance::{DEFAULT_INSTANCE, InstanceName, InstanceNameError};
pub use impedance::{CartesianParams, ContactParams};
pub use joint::JointParams;
pub use logger::{Compression, LoggerParams};
pub use plant::{DisturbanceParams, DisturbancePlacement, PlantParams};
pub use scenario::{
    ArmScenario, DEFAULT_ARM_STEP_TIME_S, DEFAULT_MOVE_DURATION_S, DEFAULT_MOVE_START_S, Reference, ScenarioParams,
};
pub use timing::{RealtimeParams, TimingParams};
pub use zenoh::{ZenohMode, ZenohParams, check_zenoh_endpoint};

/// The whole stack's configuration (every default is the paper's Table 1 or a documented choice).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Instance name: prefix of this run's iceoryx2 resources, so two stacks (or two parallel
    /// tests) on one machine never see each other. `[A-Za-z0-9_-]`, 1..=32 characters.
    pub instance: InstanceName,
    /// The flexible joint's physical parameters (paper Table 1).
    pub joint: JointParams,
    /// Settings of the simulated plant only (integration, sensor model, safety limits).
    pub plant: PlantParams,
    /// The disturbance rho_m(t) = offset + amplitude sin(frequency t).
    pub disturbance: DisturbanceParams,
    /// The torque controller: gains, mode, DOB settings.
    pub controller: ControllerParams,
    /// The reference to follow and the run length.
    pub scenario: ScenarioParams,
    /// The control period and the controller's phase in it.
    pub timing: TimingParams,
    /// CPU placement, scheduling priority and memory locking.
    pub realtime: RealtimeParams,
    /// The MCAP logger.
    pub logger: LoggerParams,
    /// The Zenoh bridge: recording and watching the run from another host (docs/REMOTE.md).
    pub zenoh: ZenohParams,
    /// An N-joint arm from a URDF instead of the one joint of `[joint]` (docs/ARM.md). Absent (the
    /// default): the 1-DOF stack, unchanged.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arm: Option<ArmParams>,
}

impl Config {
    /// Parse and validate a TOML document.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Read, parse and validate a TOML file.
    ///
    /// A file may start from another: `base = "panda.toml"` (relative to the file) takes every key
    /// of that file and lets this one's override them, table by table (an array of tables, such
    /// as `[[arm.joint]]`, is replaced as a whole). So a study is a few lines on top of a preset
    /// (`config/panda-step.toml`) instead of a copy of it that could drift. Bases may chain, at
    /// most [`MAX_BASE_DEPTH`] deep; a cycle is refused.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let origin = path.display().to_string();
        let text = flexjoint_files::read_bounded_to_string(path, flexjoint_files::MAX_CONFIG_BYTES)
            .map_err(|source| ConfigError::Read { path: origin.clone(), source })?;
        let layered = toml::from_str::<toml::Table>(&text).is_ok_and(|t| t.contains_key("base"));
        if !layered {
            // Parsed from the text itself, so that an error points at the file's own line.
            let mut cfg = Self::from_toml_str(&text, &origin)?;
            cfg.make_paths_absolute(path);
            return Ok(cfg);
        }
        let table = Self::layered_table(path, 0)?;
        let text = toml::to_string(&table)
            .map_err(|e| ConfigError::Parse { origin: origin.clone(), message: e.to_string() })?;
        Self::from_toml_str(&text, &format!("{origin} (over its base)"))
    }

    /// Paths in the file at `path` are relative to it, and become absolute here (see
    /// [`Self::layered_table`]).
    fn make_paths_absolute(&mut self, path: &Path) {
        let base = std::path::absolute(path)
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
            .unwrap_or_else(|| PathBuf::from("."));
        let z = &mut self.zenoh;
        for f in [&mut z.config_file, &mut z.password_file, &mut z.users_file] {
            if !f.is_empty() && Path::new(f.as_str()).is_relative() {
                *f = base.join(f.as_str()).display().to_string();
            }
        }
        if let Some(arm) = &mut self.arm
            && Path::new(arm.urdf.as_str()).is_relative()
        {
            arm.urdf = base.join(arm.urdf.as_str()).display().to_string();
        }
    }

    /// The TOML table of `path` over its `base` (if any), every relative path in each file already
    /// made absolute against that file's directory: the effective config, copied into a run
    /// directory and read by processes started elsewhere, then still names the same files
    /// (`--config config/panda.toml` from the repository's root included).
    fn layered_table(path: &Path, depth: usize) -> Result<toml::Table, ConfigError> {
        let origin = path.display().to_string();
        // A regular file within a bound: a FIFO or a device named as the config is refused.
        let text = flexjoint_files::read_bounded_to_string(path, flexjoint_files::MAX_CONFIG_BYTES)
            .map_err(|source| ConfigError::Read { path: origin.clone(), source })?;
        let mut table: toml::Table = toml::from_str(&text)
            .map_err(|e| ConfigError::Parse { origin: origin.clone(), message: e.to_string().trim_end().to_owned() })?;
        let dir = std::path::absolute(path)
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
            .unwrap_or_else(|| PathBuf::from("."));
        let absolute = |v: &mut toml::Value| {
            if let toml::Value::String(f) = v
                && !f.is_empty()
                && Path::new(f.as_str()).is_relative()
            {
                *f = dir.join(f.as_str()).display().to_string();
            }
        };
        for (section, key) in
            [("zenoh", "config_file"), ("zenoh", "password_file"), ("zenoh", "users_file"), ("arm", "urdf")]
        {
            if let Some(v) = table.get_mut(section).and_then(|t| t.as_table_mut()).and_then(|t| t.get_mut(key)) {
                absolute(v);
            }
        }
        let Some(base) = table.remove("base") else { return Ok(table) };
        let toml::Value::String(base) = base else {
            return Err(invalid("base", base, "the file name of the config this one starts from, e.g. \"panda.toml\""));
        };
        if depth >= MAX_BASE_DEPTH {
            return Err(invalid(
                "base",
                format!("{base:?} in {origin}"),
                &format!("at most {MAX_BASE_DEPTH} configs deep (is there a cycle?)"),
            ));
        }
        let mut merged = Self::layered_table(&dir.join(&base), depth + 1)?;
        merge_tables(&mut merged, table);
        Ok(merged)
    }

    /// The file if given, else the defaults (validated either way).
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        match path {
            Some(p) => Self::from_file(p),
            None => {
                let cfg = Self::default();
                cfg.validate()?;
                Ok(cfg)
            }
        }
    }

    /// The effective config as TOML.
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("config serialises to TOML")
    }

    /// Check every value; the first bad one is reported.
    ///
    /// Section by section, in file order, then across sections: which error a config with several
    /// bad values gets is part of the behaviour (the tests pin it).
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.joint.validate()?;
        self.timing.validate()?;
        // Every bound counted in periods below uses the period just validated.
        let period_s = self.timing.period_s;
        self.plant.validate(period_s)?;
        self.disturbance.validate()?;
        self.controller.validate(period_s)?;
        self.scenario.validate(period_s)?;
        self.realtime.validate()?;
        self.logger.validate()?;
        self.zenoh.validate()?;
        if let Some(arm) = &self.arm {
            arm.validate(period_s)?;
        }
        self.validate_arm_scenario()
    }

    /// The arm-only `[scenario]` keys against `[arm]` (what can be checked without the URDF):
    /// without `[arm]` they must be absent; with it they must fit its joints, and what the arm's
    /// simulation does not model is refused.
    fn validate_arm_scenario(&self) -> Result<(), ConfigError> {
        let s = &self.scenario;
        let Some(arm) = &self.arm else {
            let only = "only with an [arm] table";
            if !s.initial_link_angles_rad.is_empty() {
                return Err(invalid(
                    "scenario.initial_link_angles_rad",
                    format!("{:?}", s.initial_link_angles_rad),
                    only,
                ));
            }
            if s.arm_scenario != ArmScenario::default() {
                return Err(invalid("scenario.arm_scenario", s.arm_scenario.as_str(), only));
            }
            if let Some(j) = s.arm_step_joint {
                return Err(invalid("scenario.arm_step_joint", j, only));
            }
            if s.arm_step_time_s != DEFAULT_ARM_STEP_TIME_S {
                return Err(invalid("scenario.arm_step_time_s", s.arm_step_time_s, only));
            }
            if !s.target_link_angles_rad.is_empty() {
                return Err(invalid(
                    "scenario.target_link_angles_rad",
                    format!("{:?}", s.target_link_angles_rad),
                    only,
                ));
            }
            if !s.tip_move_m.is_empty() {
                return Err(invalid("scenario.tip_move_m", format!("{:?}", s.tip_move_m), only));
            }
            if s.move_start_s != DEFAULT_MOVE_START_S {
                return Err(invalid("scenario.move_start_s", s.move_start_s, only));
            }
            if s.move_duration_s != DEFAULT_MOVE_DURATION_S {
                return Err(invalid("scenario.move_duration_s", s.move_duration_s, only));
            }
            if self.plant.contact.is_some() {
                return Err(invalid(
                    "plant.contact",
                    "a [plant.contact] table",
                    "only with an [arm] table (the plane is touched by the arm's tip)",
                ));
            }
            return Ok(());
        };
        let n = arm.joints.len();
        let q0 = &s.initial_link_angles_rad;
        if !(q0.is_empty() || q0.len() == n) || q0.iter().any(|q| !q.is_finite()) {
            return Err(invalid(
                "scenario.initial_link_angles_rad",
                format!("{q0:?}"),
                &format!("{n} finite angles (one per [[arm.joint]]), or [] for all zero"),
            ));
        }
        if let Some(j) = s.arm_step_joint
            && !(1..=n).contains(&j)
        {
            return Err(invalid("scenario.arm_step_joint", j, &format!("1 ..= {n} (a [[arm.joint]] in file order)")));
        }
        if s.arm_step_joint.is_some() && s.arm_scenario == ArmScenario::Free {
            return Err(invalid(
                "scenario.arm_step_joint",
                s.arm_step_joint.unwrap_or(0),
                "absent with arm_scenario = \"free\" (no controller)",
            ));
        }
        non_negative("scenario.arm_step_time_s", s.arm_step_time_s)?;
        self.validate_arm_moves(arm)?;
        // What the arm's simulation does not model yet: refused rather than silently ignored.
        if s.command_delay_s != 0.0 {
            return Err(invalid(
                "scenario.command_delay_s",
                s.command_delay_s,
                "0 with [arm] (not modelled for the arm yet)",
            ));
        }
        // The paper's references drive its one joint; an arm's desired torques come from
        // `scenario.arm_scenario`. A tracking reference (or `--scenario tracking`) would be ignored.
        if s.reference != Reference::Step {
            return Err(invalid(
                "scenario.reference",
                s.reference.as_str(),
                "\"step\" with [arm] (--scenario/scenario.reference drive the paper's joint; an arm follows scenario.arm_scenario and scenario.arm_step_joint)",
            ));
        }
        Ok(())
    }

    /// The keys of the impedance scenarios against `[arm]`: each names what it needs, and what it
    /// does not use must be absent (a target of another scenario would be silently ignored).
    fn validate_arm_moves(&self, arm: &ArmParams) -> Result<(), ConfigError> {
        let s = &self.scenario;
        let n = arm.joints.len();
        let what = s.arm_scenario;
        if what.joint_impedance()
            && let Some(i) = arm.joints.iter().position(|j| j.impedance_stiffness_nm_per_rad.is_none())
        {
            return Err(ConfigError::InvalidArmJoint {
                joint: i + 1,
                field: "impedance_stiffness_nm_per_rad",
                value: "absent".to_owned(),
                allowed: format!("a stiffness [Nm/rad] on every joint with arm_scenario = \"{}\"", what.as_str()),
            });
        }
        let t = &s.target_link_angles_rad;
        match what {
            ArmScenario::JointMove if t.len() != n || t.iter().any(|q| !q.is_finite()) => {
                return Err(invalid(
                    "scenario.target_link_angles_rad",
                    format!("{t:?}"),
                    &format!("{n} finite angles (one per [[arm.joint]]) with arm_scenario = \"joint-move\""),
                ));
            }
            ArmScenario::JointMove => {}
            _ if !t.is_empty() => {
                return Err(invalid(
                    "scenario.target_link_angles_rad",
                    format!("{t:?}"),
                    "absent unless arm_scenario = \"joint-move\"",
                ));
            }
            _ => {}
        }
        let m = &s.tip_move_m;
        match what {
            ArmScenario::CartesianMove
                if m.len() != 3
                    || m.iter().any(|x| !x.is_finite())
                    || m.iter().map(|x| x * x).sum::<f64>().sqrt() > MAX_TIP_MOVE_M =>
            {
                return Err(invalid(
                    "scenario.tip_move_m",
                    format!("{m:?}"),
                    &format!(
                        "[x, y, z], three finite numbers [m] at most {MAX_TIP_MOVE_M} m long, with arm_scenario = \"cartesian-move\""
                    ),
                ));
            }
            ArmScenario::CartesianMove => {}
            _ if !m.is_empty() => {
                return Err(invalid(
                    "scenario.tip_move_m",
                    format!("{m:?}"),
                    "absent unless arm_scenario = \"cartesian-move\"",
                ));
            }
            _ => {}
        }
        non_negative("scenario.move_start_s", s.move_start_s)?;
        check::positive("scenario.move_duration_s", s.move_duration_s)
    }

    /// What only this machine can answer, checked when the stack starts (`launch` and the roles),
    /// not at load: the CPUs of `[realtime]` must be online here.
    pub fn check_host(&self) -> Result<(), ConfigError> {
        let (r, cpus) = (&self.realtime, online_cpus());
        cpu("realtime.controller_cpu", r.controller_cpu, cpus)?;
        cpu("realtime.plant_cpu", r.plant_cpu, cpus)?;
        cpu("realtime.logger_cpu", r.logger_cpu, cpus)?;
        let z = &self.zenoh.config_file;
        if !z.is_empty() && !Path::new(z).is_file() {
            return Err(invalid("zenoh.config_file", format!("{z:?}"), "an existing Zenoh JSON5 config file, or \"\""));
        }
        for (key, f) in self.zenoh.secret_files() {
            flexjoint_files::read_secret(Path::new(f))
                .map_err(|e| invalid(key, format!("{f:?}"), &format!("a file only its owner can read ({e})")))?;
        }
        Ok(())
    }

    /// Settings that validate but cannot work as meant (physically implausible or unreachable), in
    /// words: printed as warnings when a config is loaded (`flexjoint` does not refuse them: a
    /// study may want one).
    pub fn warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        let (j, h, t) = (&self.joint, self.plant.integration_step_s, self.timing.period_s);
        // The joint's torque resonance, eq. (7): omega^2 = a = ks (1/(n^2 Jm) + 1/Jl).
        let a = j.stiffness_nm_per_rad
            * (1.0 / (j.gear_ratio * j.gear_ratio * j.motor_inertia_kgm2) + 1.0 / j.link_inertia_kgm2);
        let omega = a.sqrt();
        let hz = |rad_s: f64| rad_s / std::f64::consts::TAU;
        if h * omega > 2.0 {
            w.push(format!(
                "plant.integration_step_s = {h} s is too long for the joint's torque resonance at {:.3e} Hz (joint.stiffness_nm_per_rad = {}): RK4 is stable only for a step below {:.3e} s — expect a safety stop (or a non-finite state) at once",
                hz(omega),
                j.stiffness_nm_per_rad,
                2.0 / omega
            ));
        }
        if t * omega > std::f64::consts::PI {
            w.push(format!(
                "the joint's torque resonance at {:.3e} Hz is above the Nyquist frequency of the control rate ({:.0} Hz, timing.period_s = {t} s): the sampled torque loop cannot control it",
                hz(omega),
                0.5 / t
            ));
        }
        if t < FASTEST_PRACTICAL_PERIOD_S {
            w.push(format!(
                "timing.period_s = {t} s ({:.0} kHz) is faster than a real-time loop can keep on ordinary hardware (wake-up latencies of tens of microseconds): expect most periods missed — a real-time launch that misses more than 1 % of its periods is DEGRADED (docs/LAUNCH.md)",
                1e-3 / t
            ));
        }
        w
    }
}

/// The longest Cartesian move a config may ask for [m]: beyond the reach of the arms this stack is
/// for (the Panda's is 0.855 m), a typo, not a task.
pub const MAX_TIP_MOVE_M: f64 = 2.0;

/// How many `base` files a config may stand on (a cycle ends here with an error).
pub const MAX_BASE_DEPTH: usize = 8;

/// `over`'s keys into `base`: tables merge key by key, anything else (numbers, strings, arrays,
/// arrays of tables) replaces.
fn merge_tables(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Fastest control period a real-time run is expected to keep on ordinary hardware [s] (wake-up
/// latencies of tens of microseconds, docs/REALTIME.md).
const FASTEST_PRACTICAL_PERIOD_S: f64 = 1e-4;

/// Number of CPUs the kernel has online.
pub fn online_cpus() -> usize {
    // SAFETY: sysconf has no preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n < 1 { 1 } else { n as usize }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod shipped_files;

#[cfg(test)]
mod fuzz;

#[cfg(test)]
mod every_field;
