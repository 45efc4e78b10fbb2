//! `[scenario]`: the reference to follow, the run length and, for an arm, its scenario.
//!
//! Why a section of its own: the simulator, the controller and the reports must run the same
//! scenario for the same number of cycles. The arm-only keys are checked against `[arm]` by the
//! config's own validation (`Config::validate`), since they need both sections.

use super::ConfigError;
use super::check::{finite, non_negative, range};
use serde::{Deserialize, Serialize};

/// The arm's scenario (`scenario.arm_scenario`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ArmScenario {
    /// Desired joint torques = gravity g(q) at the measured link angles, from the controller's
    /// own model of the URDF (the arm floats), plus a torque step on `scenario.arm_step_joint`.
    #[default]
    GravityComp,
    /// No controller: zero motor torque, no disturbance, released at rest with unloaded springs
    /// (a physics check: with zero damping the total energy is conserved).
    Free,
    /// Joint impedance about the start pose: tau_d = g(q) + K_q (q_start − q) − D_q q' (the
    /// per-joint `impedance_*` keys of `[[arm.joint]]`).
    Hold,
    /// Joint impedance along a minimum-jerk move from the start pose to
    /// `scenario.target_link_angles_rad`, from `move_start_s` over `move_duration_s`.
    JointMove,
    /// Cartesian impedance (`[arm.cartesian]`) about the tip's start pose.
    CartesianHold,
    /// Cartesian impedance along a minimum-jerk move of the tip by `scenario.tip_move_m` (base
    /// frame, orientation held), from `move_start_s` over `move_duration_s`; with a
    /// `[plant.contact]` plane in the way, a push against it.
    CartesianMove,
}

impl ArmScenario {
    /// The name used in the config.
    pub fn as_str(self) -> &'static str {
        match self {
            ArmScenario::GravityComp => "gravity-comp",
            ArmScenario::Free => "free",
            ArmScenario::Hold => "hold",
            ArmScenario::JointMove => "joint-move",
            ArmScenario::CartesianHold => "cartesian-hold",
            ArmScenario::CartesianMove => "cartesian-move",
        }
    }

    /// Joint impedance (`hold`, `joint-move`).
    pub fn joint_impedance(self) -> bool {
        matches!(self, ArmScenario::Hold | ArmScenario::JointMove)
    }

    /// Cartesian impedance (`cartesian-hold`, `cartesian-move`).
    pub fn cartesian_impedance(self) -> bool {
        matches!(self, ArmScenario::CartesianHold | ArmScenario::CartesianMove)
    }
    fn is_default(&self) -> bool {
        *self == ArmScenario::default()
    }
}

/// The reference trajectory (config `scenario.reference`, command line `--scenario`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Reference {
    /// tau_d = step_nm from the first sample on, tau_d' = 0 (no derivative kick).
    Step,
    /// tau_d = A sin(w t), eq. (12), with the analytic tau_d' = A w cos(w t).
    Tracking,
}

impl Reference {
    /// The name used in the config and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Reference::Step => "step",
            Reference::Tracking => "tracking",
        }
    }
}

/// The scenario: reference and duration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioParams {
    /// "step" or "tracking".
    pub reference: Reference,
    /// Step height [Nm] (the paper's regulation case: 2).
    pub step_nm: f64,
    /// Tracking amplitude A [Nm] of tau_d = A sin(w t) (eq. 12: 2).
    pub tracking_amplitude_nm: f64,
    /// Tracking frequency w [rad/s] (eq. 12: 2).
    pub tracking_frequency_rad_per_s: f64,
    /// Run length [s].
    pub duration_s: f64,
    /// Extra command delay in `flexjoint simulate` only [s] (0 = the command acts over
    /// [t_k, t_k + period)). At most 10 periods.
    pub command_delay_s: f64,
    /// Arm only: the link angles q(0) [rad], one per `[[arm.joint]]`; empty = all zero. Also the
    /// nominal pose of the per-joint nominal link inertias.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub initial_link_angles_rad: Vec<f64>,
    /// Arm only: "gravity-comp" (default), "free", "hold", "joint-move", "cartesian-hold" or
    /// "cartesian-move".
    #[serde(skip_serializing_if = "ArmScenario::is_default")]
    pub arm_scenario: ArmScenario,
    /// Arm only, gravity-comp: the joint (1 ..= N, as in `[[arm.joint]]` order) that gets a torque
    /// step of `step_nm` on top of gravity compensation; absent = gravity compensation alone.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arm_step_joint: Option<usize>,
    /// Arm only: when the step starts [s] (default 0.5 s, the start of the metrics window).
    #[serde(skip_serializing_if = "is_default_arm_step_time")]
    pub arm_step_time_s: f64,
    /// Arm only, `joint-move`: the link angles to move to [rad], one per `[[arm.joint]]`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub target_link_angles_rad: Vec<f64>,
    /// Arm only, `cartesian-move`: how far the tip moves, [x, y, z] in the URDF's root frame [m].
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub tip_move_m: Vec<f64>,
    /// Arm only, the moves: when the move starts [s] (default 0.5 s).
    #[serde(skip_serializing_if = "is_default_move_start")]
    pub move_start_s: f64,
    /// Arm only, the moves: how long it lasts, a minimum-jerk profile [s] (default 2 s).
    #[serde(skip_serializing_if = "is_default_move_duration")]
    pub move_duration_s: f64,
}

/// Default of [`ScenarioParams::move_start_s`] [s].
pub const DEFAULT_MOVE_START_S: f64 = 0.5;
/// Default of [`ScenarioParams::move_duration_s`] [s].
pub const DEFAULT_MOVE_DURATION_S: f64 = 2.0;

fn is_default_move_start(v: &f64) -> bool {
    *v == DEFAULT_MOVE_START_S
}

fn is_default_move_duration(v: &f64) -> bool {
    *v == DEFAULT_MOVE_DURATION_S
}

/// Default of [`ScenarioParams::arm_step_time_s`] [s].
pub const DEFAULT_ARM_STEP_TIME_S: f64 = 0.5;

fn is_default_arm_step_time(v: &f64) -> bool {
    *v == DEFAULT_ARM_STEP_TIME_S
}

impl Default for ScenarioParams {
    fn default() -> Self {
        Self {
            reference: Reference::Step,
            step_nm: 2.0,
            tracking_amplitude_nm: 2.0,
            tracking_frequency_rad_per_s: 2.0,
            duration_s: 10.0,
            command_delay_s: 0.0,
            initial_link_angles_rad: Vec::new(),
            arm_scenario: ArmScenario::GravityComp,
            arm_step_joint: None,
            arm_step_time_s: DEFAULT_ARM_STEP_TIME_S,
            target_link_angles_rad: Vec::new(),
            tip_move_m: Vec::new(),
            move_start_s: DEFAULT_MOVE_START_S,
            move_duration_s: DEFAULT_MOVE_DURATION_S,
        }
    }
}

impl ScenarioParams {
    /// The values of `[scenario]` that hold for any joint count, against the control period
    /// `period_s` (`timing.period_s`, already validated): finite references, a duration of one
    /// period ..= 7 days, a command delay of at most 10 periods.
    pub(super) fn validate(&self, period_s: f64) -> Result<(), ConfigError> {
        finite("scenario.step_nm", self.step_nm)?;
        finite("scenario.tracking_amplitude_nm", self.tracking_amplitude_nm)?;
        non_negative("scenario.tracking_frequency_rad_per_s", self.tracking_frequency_rad_per_s)?;
        range("scenario.duration_s", self.duration_s, period_s, 7.0 * 24.0 * 3600.0, "one period ..= 7 days")?;
        range(
            "scenario.command_delay_s",
            self.command_delay_s,
            0.0,
            10.0 * period_s,
            &format!("0 ..= 10 periods ({} s)", 10.0 * period_s),
        )
    }
}
