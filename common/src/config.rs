//! The one TOML config of the whole stack.
//!
//! Why one file: the plant simulator, the controller, the logger and the launcher must agree on
//! the joint's parameters, the period and the instance name. Each process reads the same file and
//! takes its own sections; nothing is passed on the command line that the file could disagree with
//! (the CLI's `--scenario`, `--mode`, `--duration` flags are applied to the parsed config, once,
//! before anything starts).
//!
//! Defaults are the paper's Table 1 (`Config::default()` is the only place they are written;
//! `config/paper.toml` is checked against it by a test). Unknown keys are rejected and every value
//! is validated: a [`ConfigError`] names the key, the value and the allowed range.
//!
//! Resolutions of the paper's gaps live here as documented defaults:
//! - Kp and Kd are not given in the paper: `kp = 1.0`, `kd_s = 0.005` (about 50 deg phase margin and
//!   12 dB gain margin at 1 kHz without delay, see docs/PHYSICS.md).
//! - Where the disturbance enters is ambiguous: `placement = "motor"` (a load torque on the motor in
//!   eq. 2') by default, `"lumped"` adds it to rho of eq. (7) instead.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

pub use flexjoint_msgs::instance::{DEFAULT_INSTANCE, InstanceName, InstanceNameError};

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

/// An arm of N flexible joints whose links come from a URDF (issue #18, docs/ARM.md).
///
/// With `[arm]` the plant is `flexjoint_arm::FlexibleArm` and the controller runs the paper's PD
/// (+ DOB) on every joint; `[joint]` and `[disturbance]` do not apply (each `[[arm.joint]]` has its
/// own), the `[controller]` table gives the shared settings (mode, discretisation, torque-rate
/// source, limits) and the defaults of the per-joint gains. The checks that need the URDF (it can
/// be read, it has as many joints as there are `[[arm.joint]]` tables) are made where the URDF is
/// loaded (`flexjoint_sim::arm`), with the same key-naming errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmParams {
    /// The URDF file, relative to the config file (resolved by [`Config::from_file`]).
    pub urdf: String,
    /// g, gravity acceleration [m/s^2], along the URDF root frame's -z.
    #[serde(default = "default_gravity_m_per_s2")]
    pub gravity_m_per_s2: f64,
    /// The chain's last link; "" = the chain down to the last revolute joint (one branch only).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub tip_link: String,
    /// Stop the plant (safety stop, zero torque) when a joint leaves the URDF's `<limit>`
    /// position range or exceeds its `velocity`. `false` only for studies that must compare
    /// control laws over the same interval even where one lets the arm run past its limits.
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub enforce_urdf_limits: bool,
    /// The controller's gravity compensation for sample k is computed at the end of cycle k−1, at
    /// the predicted angles q + T q', so the sample-to-command path does not hold the rigid-body
    /// model (`flexjoint_controller::arm`). `false`: g(q_k) of the sample itself, inside the path.
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub predict_gravity: bool,
    /// One table per revolute joint of the chain, in chain order (`[[arm.joint]]`).
    #[serde(rename = "joint", default)]
    pub joints: Vec<ArmJointParams>,
}

fn yes() -> bool {
    true
}

fn is_true(b: &bool) -> bool {
    *b
}

fn default_gravity_m_per_s2() -> f64 {
    9.81
}

/// One flexible joint of the arm: the physics (names of the `[joint]` keys; the link's inertia
/// comes from the URDF) and its controller settings (names of the `[controller]` keys; a missing
/// one takes the `[controller]` value).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmJointParams {
    /// n, gear ratio motor:link [-].
    pub gear_ratio: f64,
    /// K, joint (torque sensor) stiffness [Nm/rad].
    pub stiffness_nm_per_rad: f64,
    /// J_m, rotor inertia on the motor side [kg m^2].
    pub motor_inertia_kgm2: f64,
    /// B_m, motor viscous friction [Nm s/rad].
    #[serde(default)]
    pub motor_damping_nms_per_rad: f64,
    /// B_l, link viscous friction [Nm s/rad].
    #[serde(default)]
    pub link_damping_nms_per_rad: f64,
    /// Kp of this joint's PD, eq. (11); default `controller.kp`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kp: Option<f64>,
    /// Kd of this joint's PD [s]; default `controller.kd_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kd_s: Option<f64>,
    /// Jn, the DOB's nominal link inertia [kg m^2]; default: the diagonal entry M_ii of the
    /// controller's own mass matrix at the nominal pose `scenario.initial_link_angles_rad`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nominal_link_inertia_kgm2: Option<f64>,
    /// fc of this joint's Q31 filter, eq. (10) [s]; default `controller.q_filter_time_constant_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_filter_time_constant_s: Option<f64>,
    /// A load torque on this joint's motor shaft, rho_m(t) = offset + amplitude sin(frequency t)
    /// (the `motor` placement of `[disturbance]`): constant part [Nm].
    #[serde(default, skip_serializing_if = "is_zero")]
    pub disturbance_offset_nm: f64,
    /// Its amplitude [Nm].
    #[serde(default, skip_serializing_if = "is_zero")]
    pub disturbance_amplitude_nm: f64,
    /// Its angular frequency [rad/s].
    #[serde(default, skip_serializing_if = "is_zero")]
    pub disturbance_frequency_rad_per_s: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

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
}

impl ArmScenario {
    /// The name used in the config.
    pub fn as_str(self) -> &'static str {
        match self {
            ArmScenario::GravityComp => "gravity-comp",
            ArmScenario::Free => "free",
        }
    }
    fn is_default(&self) -> bool {
        *self == ArmScenario::default()
    }
}

/// Physical parameters of the one-degree-of-freedom flexible joint, paper Table 1.
///
/// The simulator takes them as the truth; the controller takes them as its model, except the link
/// inertia, for which it uses [`ControllerParams::nominal_link_inertia_kgm2`] (the paper's Jn).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JointParams {
    /// ks, joint (torque sensor) stiffness [Nm/rad]. Table 1 prints "114 kNm/rad".
    pub stiffness_nm_per_rad: f64,
    /// m, link mass [kg].
    pub link_mass_kg: f64,
    /// n, gear ratio motor:link [-].
    pub gear_ratio: f64,
    /// l, link length (pivot to centre of mass) [m].
    pub link_length_m: f64,
    /// Jl, link inertia about the pivot [kg m^2].
    pub link_inertia_kgm2: f64,
    /// Jm, motor (rotor) inertia [kg m^2].
    pub motor_inertia_kgm2: f64,
    /// bm, motor viscous friction [Nm s/rad].
    pub motor_damping_nms_per_rad: f64,
    /// bl, link viscous friction [Nm s/rad]. Not in the paper (0 there); see docs/PHYSICS.md on
    /// the link-pendulum mode under PD+DOB.
    pub link_damping_nms_per_rad: f64,
    /// g, gravity acceleration [m/s^2].
    pub gravity_m_per_s2: f64,
}

impl Default for JointParams {
    fn default() -> Self {
        Self {
            stiffness_nm_per_rad: 114_000.0,
            link_mass_kg: 3.6,
            gear_ratio: 300.0,
            link_length_m: 0.5,
            link_inertia_kgm2: 0.2219,
            motor_inertia_kgm2: 0.004,
            motor_damping_nms_per_rad: 0.001,
            link_damping_nms_per_rad: 0.0,
            gravity_m_per_s2: 9.81,
        }
    }
}

/// Settings of the simulated plant that a real joint would not have.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantParams {
    /// Fixed RK4 step [s]. Must divide the control period into a whole number of steps.
    /// Default 100 us: h times the fastest mode of Table 1 (sqrt(a) = 717 rad/s) is 0.07, and
    /// halving it changes the metrics by < 1e-8 relative (docs/PHYSICS.md §1).
    pub integration_step_s: f64,
    /// Standard deviation of additive Gaussian noise on the torque sensor [Nm]; 0 = ideal. With
    /// `[arm]`: every joint's sensor, each with its own noise stream.
    pub torque_noise_std_nm: f64,
    /// Encoder resolution [counts per revolution] of both encoders; 0 = ideal (no quantisation).
    /// With `[arm]`: every joint's two encoders.
    pub encoder_counts_per_rev: u32,
    /// Seed of the sensor-noise generator (runs are deterministic for a given seed; an arm's
    /// joint 1 draws the one-joint plant's stream, the others streams of their own).
    pub noise_seed: u64,
    /// Safety limit on |q| [rad]: the plant stops safely beyond it.
    pub link_angle_limit_rad: f64,
    /// Safety limit on |q'| [rad/s].
    pub link_velocity_limit_rad_per_s: f64,
    /// The actuator's torque limit [Nm]: commands beyond it are clamped by the plant.
    pub motor_torque_limit_nm: f64,
    /// Command watchdog [s]: in real-time mode, if no command arrives for this long the plant
    /// applies zero motor torque and flags every sample, until commands resume.
    pub command_watchdog_s: f64,
}

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            integration_step_s: 1e-4,
            torque_noise_std_nm: 0.0,
            encoder_counts_per_rev: 0,
            noise_seed: 1,
            link_angle_limit_rad: 3.0,
            link_velocity_limit_rad_per_s: 30.0,
            motor_torque_limit_nm: 200.0,
            command_watchdog_s: 0.005,
        }
    }
}

/// Where the disturbance of the paper's simulations enters the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DisturbancePlacement {
    /// rho_m of eq. (2'): a load torque on the motor shaft [Nm]. The default: it is what eq. (2)
    /// names rho_m, and with Table 1's stiffness it is the only reading under which an amplitude
    /// of 40 has a visible effect on the joint torque, as the paper's figures show.
    Motor,
    /// Added to the lumped rho of eq. (7) [Nm/s^2]; with ks = 114 000 Nm/rad its effect on tau is
    /// about 1e-4 Nm.
    Lumped,
}

/// The disturbance rho_m(t) = offset + amplitude sin(frequency t).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisturbanceParams {
    /// Amplitude: Nm for `motor` placement, Nm/s^2 for `lumped` placement. The paper: 40.
    pub amplitude: f64,
    /// Angular frequency [rad/s]. The paper: 20 pi (10 Hz).
    pub frequency_rad_per_s: f64,
    /// Constant part, same unit as `amplitude` (0 in the paper; used to test the DOB).
    pub offset: f64,
    /// Where it enters: "motor" or "lumped".
    pub placement: DisturbancePlacement,
}

impl Default for DisturbanceParams {
    fn default() -> Self {
        Self {
            amplitude: 40.0,
            frequency_rad_per_s: 20.0 * std::f64::consts::PI,
            offset: 0.0,
            placement: DisturbancePlacement::Motor,
        }
    }
}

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
}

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
        }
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
    /// Arm only: "gravity-comp" (default) or "free".
    #[serde(skip_serializing_if = "ArmScenario::is_default")]
    pub arm_scenario: ArmScenario,
    /// Arm only, gravity-comp: the joint (1 ..= N, as in `[[arm.joint]]` order) that gets a torque
    /// step of `step_nm` on top of gravity compensation; absent = gravity compensation alone.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arm_step_joint: Option<usize>,
    /// Arm only: when the step starts [s] (default 0.5 s, the start of the metrics window).
    #[serde(skip_serializing_if = "is_default_arm_step_time")]
    pub arm_step_time_s: f64,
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
        }
    }
}

/// The control period and phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimingParams {
    /// Control period [s] (1 kHz in the paper's setting: 0.001).
    pub period_s: f64,
    /// In real-time mode the controller wakes this long after each sensor tick [s].
    pub controller_phase_offset_s: f64,
    /// If the sample of this tick is not there at the wake-up (the plant is late), the controller
    /// polls for it this much longer before it skips the cycle [s].
    pub sensor_wait_s: f64,
}

impl Default for TimingParams {
    fn default() -> Self {
        Self { period_s: 0.001, controller_phase_offset_s: 0.000125, sensor_wait_s: 0.0003 }
    }
}

/// CPU placement, scheduling and memory locking of the processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeParams {
    /// CPU the controller's 1 kHz thread is pinned to.
    pub controller_cpu: usize,
    /// SCHED_FIFO priority of the controller thread, 1..=99.
    pub controller_priority: u8,
    /// CPU of the plant simulator.
    pub plant_cpu: usize,
    /// SCHED_FIFO priority of the plant simulator, 1..=99; 0 = normal scheduling.
    pub plant_priority: u8,
    /// CPU of the logger (runs at normal priority).
    pub logger_cpu: usize,
    /// Lock all memory of the real-time processes (mlockall) before their loops start.
    pub lock_memory: bool,
    /// CPU latency (PM QoS) limit the real-time processes hold on `/dev/cpu_dma_latency` for the
    /// whole run [us]: idle CPUs then never enter a state slower to leave (0 = poll, never halt;
    /// what cyclictest holds). -1 = leave the machine's idle policy alone.
    pub cpu_dma_latency_us: i64,
}

impl RealtimeParams {
    /// The CPU latency request to hold [us], or None to leave the idle policy alone.
    pub fn cpu_latency_request_us(&self) -> Option<u32> {
        u32::try_from(self.cpu_dma_latency_us).ok()
    }
}

impl Default for RealtimeParams {
    fn default() -> Self {
        Self {
            controller_cpu: 1,
            controller_priority: 80,
            plant_cpu: 0,
            plant_priority: 70,
            logger_cpu: 0,
            lock_memory: true,
            cpu_dma_latency_us: 0,
        }
    }
}

/// MCAP compression of the logger's chunks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// zstd (Foxglove's and mcap's default).
    Zstd,
    /// lz4: faster, bigger.
    Lz4,
    /// No compression.
    None,
}

/// The MCAP logger.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoggerParams {
    /// Directory for run files (MCAP, .hgrm), created if missing.
    pub output_dir: String,
    /// Uncompressed chunk size target [bytes]: bounds what a crash of the logger loses.
    pub chunk_size_bytes: u64,
    /// "zstd", "lz4" or "none".
    pub compression: Compression,
}

impl Default for LoggerParams {
    fn default() -> Self {
        Self { output_dir: "runs".to_owned(), chunk_size_bytes: 256 * 1024, compression: Compression::Zstd }
    }
}

/// Zenoh's role for a process of ours: a peer (talks to peers and routers directly) or a client
/// (talks through one router, e.g. `zenohd`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// Zenoh peer.
    #[default]
    Peer,
    /// Zenoh client of a router.
    Client,
}

impl ZenohMode {
    /// The name Zenoh's own config uses.
    pub fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
        }
    }
}

/// The Zenoh bridge (`flexjoint bridge`) and the remote logger (`flexjoint logger --zenoh-connect`).
///
/// The endpoints here are used when no `--zenoh-listen`/`--zenoh-connect` is given on the command
/// line; Zenoh's multicast scouting is off, so nothing connects unless told where.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohParams {
    /// "peer" or "client".
    pub mode: ZenohMode,
    /// Endpoints to listen on, e.g. `["tcp/0.0.0.0:7447"]` (this build: TCP only).
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `["tcp/robot:7447"]` or a router's.
    pub connect: Vec<String>,
    /// MCAP channel names to bridge (e.g. `["/joint/sensor", "/log"]`); empty: every channel.
    pub topics: Vec<String>,
    /// Optional Zenoh JSON5 config file (relative to this config file), read first; `mode` and the
    /// endpoints above (or the command line's) are then set on top of it. "" = none.
    pub config_file: String,
    /// Messages the bridge holds for the network before it drops (and counts) new ones: what a
    /// stalled or vanished remote side can cost, never the control loop.
    pub queue_messages: usize,
}

impl Default for ZenohParams {
    fn default() -> Self {
        Self {
            mode: ZenohMode::Peer,
            listen: Vec::new(),
            connect: Vec::new(),
            topics: Vec::new(),
            config_file: String::new(),
            // Two seconds of every 1 kHz topic.
            queue_messages: 8192,
        }
    }
}

impl ZenohParams {
    /// The topics to bridge (every one when `topics` is empty; the names were validated).
    pub fn bridged_topics(&self) -> Vec<crate::topics::Topic> {
        let all = crate::topics::Topic::ALL.into_iter();
        if self.topics.is_empty() {
            return all.collect();
        }
        all.filter(|t| self.topics.iter().any(|n| n == t.channel())).collect()
    }
}

/// Check a Zenoh endpoint as this build can use it: `tcp/<host>:<port>` (only Zenoh's TCP transport
/// is compiled in), host a name, an IPv4 address or a bracketed IPv6 address.
pub fn check_zenoh_endpoint(key: &'static str, endpoint: &str) -> Result<(), ConfigError> {
    let allowed =
        "tcp/<host>:<port>, e.g. tcp/0.0.0.0:7447 or tcp/[::1]:7447 (this build has Zenoh's TCP transport only)";
    let bad = || invalid(key, format!("{endpoint:?}"), allowed);
    let addr = endpoint.strip_prefix("tcp/").ok_or_else(bad)?;
    let (host, port) = addr.rsplit_once(':').ok_or_else(bad)?;
    let host_ok = if let Some(v6) = host.strip_prefix('[').and_then(|h| h.strip_suffix(']')) {
        v6.parse::<std::net::Ipv6Addr>().is_ok()
    } else {
        !host.is_empty() && host.chars().all(|c| c.is_ascii_alphanumeric() || c == '.' || c == '-')
    };
    if !host_ok || port.parse::<u16>().is_err() {
        return Err(bad());
    }
    Ok(())
}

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
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.display().to_string(), source })?;
        let mut cfg = Self::from_toml_str(&text, &path.display().to_string())?;
        // Paths in the file are relative to it, and become absolute here: the effective config,
        // copied into a run directory and read by processes started elsewhere, then still names
        // the same file (`--config config/panda.toml` from the repository's root included).
        let base = std::path::absolute(path)
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
            .unwrap_or_else(|| PathBuf::from("."));
        let z = &mut cfg.zenoh.config_file;
        if !z.is_empty() && Path::new(z.as_str()).is_relative() {
            *z = base.join(z.as_str()).display().to_string();
        }
        if let Some(arm) = &mut cfg.arm
            && Path::new(arm.urdf.as_str()).is_relative()
        {
            arm.urdf = base.join(arm.urdf.as_str()).display().to_string();
        }
        Ok(cfg)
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

    /// Number of control periods in the scenario.
    pub fn cycles(&self) -> u64 {
        (self.scenario.duration_s / self.timing.period_s).round() as u64
    }

    /// Number of RK4 steps per control period.
    pub fn substeps_per_period(&self) -> u32 {
        (self.timing.period_s / self.plant.integration_step_s).round() as u32
    }

    /// Check every value; the first bad one is reported.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let j = &self.joint;
        positive("joint.stiffness_nm_per_rad", j.stiffness_nm_per_rad)?;
        positive("joint.link_mass_kg", j.link_mass_kg)?;
        positive("joint.gear_ratio", j.gear_ratio)?;
        positive("joint.link_length_m", j.link_length_m)?;
        positive("joint.link_inertia_kgm2", j.link_inertia_kgm2)?;
        positive("joint.motor_inertia_kgm2", j.motor_inertia_kgm2)?;
        non_negative("joint.motor_damping_nms_per_rad", j.motor_damping_nms_per_rad)?;
        non_negative("joint.link_damping_nms_per_rad", j.link_damping_nms_per_rad)?;
        non_negative("joint.gravity_m_per_s2", j.gravity_m_per_s2)?;

        let t = &self.timing;
        range("timing.period_s", t.period_s, 1e-5, 0.1, "1e-5 ..= 0.1 s")?;
        range(
            "timing.controller_phase_offset_s",
            t.controller_phase_offset_s,
            0.0,
            t.period_s * 0.9,
            &format!("0 ..= 0.9 period = {} s", t.period_s * 0.9),
        )?;
        range(
            "timing.sensor_wait_s",
            t.sensor_wait_s,
            0.0,
            t.period_s * 0.9 - t.controller_phase_offset_s,
            &format!(
                "0 ..= 0.9 period - controller_phase_offset_s = {} s",
                t.period_s * 0.9 - t.controller_phase_offset_s
            ),
        )?;

        let p = &self.plant;
        range("plant.integration_step_s", p.integration_step_s, 1e-7, t.period_s, "1e-7 s ..= timing.period_s")?;
        let ratio = t.period_s / p.integration_step_s;
        if (ratio - ratio.round()).abs() > 1e-6 * ratio || ratio.round() > 100_000.0 {
            return Err(ConfigError::Invalid {
                key: "plant.integration_step_s",
                value: p.integration_step_s.to_string(),
                allowed: format!(
                    "a whole fraction (at most 1/100000) of timing.period_s = {} s, e.g. {}",
                    t.period_s,
                    t.period_s / 100.0
                ),
            });
        }
        non_negative("plant.torque_noise_std_nm", p.torque_noise_std_nm)?;
        positive("plant.link_angle_limit_rad", p.link_angle_limit_rad)?;
        positive("plant.link_velocity_limit_rad_per_s", p.link_velocity_limit_rad_per_s)?;
        positive("plant.motor_torque_limit_nm", p.motor_torque_limit_nm)?;
        range(
            "plant.command_watchdog_s",
            p.command_watchdog_s,
            2.0 * t.period_s,
            1.0,
            &format!("2 periods ({} s) ..= 1 s", 2.0 * t.period_s),
        )?;

        let d = &self.disturbance;
        finite("disturbance.amplitude", d.amplitude)?;
        non_negative("disturbance.frequency_rad_per_s", d.frequency_rad_per_s)?;
        finite("disturbance.offset", d.offset)?;

        let c = &self.controller;
        non_negative("controller.kp", c.kp)?;
        non_negative("controller.kd_s", c.kd_s)?;
        positive("controller.nominal_link_inertia_kgm2", c.nominal_link_inertia_kgm2)?;
        // fc must be resolvable at the sampling rate: below one period the DOB's poles at -1/fc lie
        // beyond Nyquist and the discrete filter no longer approximates Q31.
        range(
            "controller.q_filter_time_constant_s",
            c.q_filter_time_constant_s,
            t.period_s,
            10.0,
            &format!("timing.period_s ({} s) ..= 10 s", t.period_s),
        )?;
        range(
            "controller.torque_rate_filter_hz",
            c.torque_rate_filter_hz,
            0.1,
            0.5 / t.period_s,
            &format!("0.1 Hz ..= Nyquist ({} Hz)", 0.5 / t.period_s),
        )?;
        positive("controller.motor_torque_limit_nm", c.motor_torque_limit_nm)?;
        range(
            "controller.sensor_timeout_s",
            c.sensor_timeout_s,
            2.0 * t.period_s,
            1.0,
            &format!("2 periods ({} s) ..= 1 s", 2.0 * t.period_s),
        )?;

        let s = &self.scenario;
        finite("scenario.step_nm", s.step_nm)?;
        finite("scenario.tracking_amplitude_nm", s.tracking_amplitude_nm)?;
        non_negative("scenario.tracking_frequency_rad_per_s", s.tracking_frequency_rad_per_s)?;
        range("scenario.duration_s", s.duration_s, t.period_s, 7.0 * 24.0 * 3600.0, "one period ..= 7 days")?;
        range(
            "scenario.command_delay_s",
            s.command_delay_s,
            0.0,
            10.0 * t.period_s,
            &format!("0 ..= 10 periods ({} s)", 10.0 * t.period_s),
        )?;

        let r = &self.realtime;
        // Portable: a config recorded on another machine must still load (simulate, report);
        // whether these CPUs exist here is `check_host`'s question, when the stack starts.
        cpu("realtime.controller_cpu", r.controller_cpu, CPU_SETSIZE)?;
        cpu("realtime.plant_cpu", r.plant_cpu, CPU_SETSIZE)?;
        cpu("realtime.logger_cpu", r.logger_cpu, CPU_SETSIZE)?;
        if !(1..=99).contains(&r.controller_priority) {
            return Err(invalid("realtime.controller_priority", r.controller_priority, "1 ..= 99 (SCHED_FIFO)"));
        }
        if r.plant_priority > 99 {
            return Err(invalid("realtime.plant_priority", r.plant_priority, "0 (normal) or 1 ..= 99 (SCHED_FIFO)"));
        }
        // The kernel's limit is an s32 of microseconds (2000 s is already "no limit" in practice).
        if !(r.cpu_dma_latency_us == -1 || (0..=2_000_000_000).contains(&r.cpu_dma_latency_us)) {
            return Err(invalid(
                "realtime.cpu_dma_latency_us",
                r.cpu_dma_latency_us,
                "0 ..= 2000000000 us, or -1 (leave the idle policy alone)",
            ));
        }

        let l = &self.logger;
        if l.output_dir.is_empty() {
            return Err(invalid("logger.output_dir", "\"\"", "a non-empty path"));
        }
        if !(4096..=64 * 1024 * 1024).contains(&l.chunk_size_bytes) {
            return Err(invalid("logger.chunk_size_bytes", l.chunk_size_bytes, "4096 ..= 67108864"));
        }

        let z = &self.zenoh;
        for e in &z.listen {
            check_zenoh_endpoint("zenoh.listen", e)?;
        }
        for e in &z.connect {
            check_zenoh_endpoint("zenoh.connect", e)?;
        }
        for t in &z.topics {
            if crate::topics::Topic::from_channel(t).is_none() {
                let names: Vec<&str> = crate::topics::Topic::ALL.iter().map(|t| t.channel()).collect();
                return Err(invalid("zenoh.topics", format!("{t:?}"), &format!("channel names: {}", names.join(", "))));
            }
        }
        if !(16..=1_048_576).contains(&z.queue_messages) {
            return Err(invalid("zenoh.queue_messages", z.queue_messages, "16 ..= 1048576"));
        }
        self.validate_arm()
    }

    /// The `[arm]` table and the arm-only scenario keys (what can be checked without the URDF).
    fn validate_arm(&self) -> Result<(), ConfigError> {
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
            return Ok(());
        };
        if arm.urdf.is_empty() {
            return Err(invalid("arm.urdf", "\"\"", "a URDF file (relative to the config file)"));
        }
        non_negative("arm.gravity_m_per_s2", arm.gravity_m_per_s2)?;
        let n = arm.joints.len();
        if n == 0 {
            return Err(invalid(
                "arm.joint",
                "no [[arm.joint]] table",
                "one [[arm.joint]] table per revolute joint of the chain",
            ));
        }
        if n > crate::samples::MAX_JOINTS {
            return Err(invalid(
                "arm.joint",
                format!("{n} [[arm.joint]] tables"),
                &format!("at most {} joints (the samples' fixed capacity)", crate::samples::MAX_JOINTS),
            ));
        }
        let period = self.timing.period_s;
        for (i, j) in arm.joints.iter().enumerate() {
            let joint = i + 1;
            let bad = |field: &'static str, value: f64, allowed: &str| ConfigError::InvalidArmJoint {
                joint,
                field,
                value: value.to_string(),
                allowed: allowed.to_owned(),
            };
            let pos = "a finite number > 0";
            let nonneg = "a finite number >= 0";
            for (field, v) in [
                ("gear_ratio", j.gear_ratio),
                ("stiffness_nm_per_rad", j.stiffness_nm_per_rad),
                ("motor_inertia_kgm2", j.motor_inertia_kgm2),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad(field, v, pos));
                }
            }
            for (field, v) in [
                ("motor_damping_nms_per_rad", j.motor_damping_nms_per_rad),
                ("link_damping_nms_per_rad", j.link_damping_nms_per_rad),
                ("kp", j.kp.unwrap_or(0.0)),
                ("kd_s", j.kd_s.unwrap_or(0.0)),
                ("disturbance_frequency_rad_per_s", j.disturbance_frequency_rad_per_s),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(bad(field, v, nonneg));
                }
            }
            for (field, v) in [
                ("disturbance_offset_nm", j.disturbance_offset_nm),
                ("disturbance_amplitude_nm", j.disturbance_amplitude_nm),
            ] {
                if !v.is_finite() {
                    return Err(bad(field, v, "a finite number"));
                }
            }
            if let Some(v) = j.nominal_link_inertia_kgm2
                && !(v.is_finite() && v > 0.0)
            {
                return Err(bad(
                    "nominal_link_inertia_kgm2",
                    v,
                    "a finite number > 0 (or absent: M_ii at the nominal pose)",
                ));
            }
            if let Some(v) = j.q_filter_time_constant_s
                && !(v.is_finite() && v >= period && v <= 10.0)
            {
                return Err(bad("q_filter_time_constant_s", v, &format!("timing.period_s ({period} s) ..= 10 s")));
            }
        }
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
        // What the arm's simulation does not model yet: refused rather than silently ignored.
        if s.command_delay_s != 0.0 {
            return Err(invalid(
                "scenario.command_delay_s",
                s.command_delay_s,
                "0 with [arm] (not modelled for the arm yet)",
            ));
        }
        Ok(())
    }

    /// The number of arm joints (0 without `[arm]`).
    pub fn arm_joints(&self) -> usize {
        self.arm.as_ref().map_or(0, |a| a.joints.len())
    }

    /// Whether the controller runs a control law (not in an arm's scenario `free`: zero torque,
    /// the plant's physics check), so that its cycles are control samples with metrics.
    pub fn runs_control_law(&self) -> bool {
        !(self.arm.is_some() && self.scenario.arm_scenario == ArmScenario::Free)
    }

    /// The number of joints the stack runs: the arm's, or the paper's one joint.
    pub fn joint_count(&self) -> usize {
        self.arm.as_ref().map_or(1, |a| a.joints.len())
    }

    /// Every joint's gear ratio n_i, joint 1 first (the paper's joint: `joint.gear_ratio`).
    pub fn gear_ratios(&self) -> Vec<f64> {
        match &self.arm {
            Some(arm) => arm.joints.iter().map(|j| j.gear_ratio).collect(),
            None => vec![self.joint.gear_ratio],
        }
    }

    /// The scenario's name in reports: an arm's `scenario.arm_scenario`, the paper's joint's
    /// `scenario.reference`.
    pub fn scenario_name(&self) -> &'static str {
        match &self.arm {
            Some(_) => self.scenario.arm_scenario.as_str(),
            None => self.scenario.reference.as_str(),
        }
    }

    /// The joint (0-based) a run's one-line summaries follow (the live timing summary's rms e,
    /// `metrics` in the reports): the arm's stepped joint, else the first.
    pub fn summary_joint(&self) -> usize {
        self.scenario.arm_step_joint.map_or(0, |j| j - 1)
    }
}

/// Number of CPUs the kernel has online.
pub fn online_cpus() -> usize {
    // SAFETY: sysconf has no preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n < 1 { 1 } else { n as usize }
}

fn invalid(key: &'static str, value: impl fmt::Display, allowed: &str) -> ConfigError {
    ConfigError::Invalid { key, value: value.to_string(), allowed: allowed.to_owned() }
}

fn finite(key: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() { Ok(()) } else { Err(invalid(key, v, "a finite number")) }
}

fn positive(key: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(invalid(key, v, "a finite number > 0")) }
}

fn non_negative(key: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 { Ok(()) } else { Err(invalid(key, v, "a finite number >= 0")) }
}

fn range(key: &'static str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi { Ok(()) } else { Err(invalid(key, v, allowed)) }
}

/// CPU indices a Linux affinity mask can hold.
const CPU_SETSIZE: usize = 1024;

fn cpu(key: &'static str, v: usize, cpus: usize) -> Result<(), ConfigError> {
    let on = if cpus == CPU_SETSIZE { "CPU_SETSIZE" } else { "CPUs online on this machine" };
    if v < cpus { Ok(()) } else { Err(invalid(key, v, &format!("0 ..= {} ({on})", cpus - 1))) }
}

impl Config {
    /// The nominal pose, one angle per joint: an arm's `scenario.initial_link_angles_rad`, or all
    /// zeros when it is not given; the paper's joint hanging at q = 0. The plant starts there; an
    /// arm's controller takes its nominal link inertias M_ii there; `flexjoint analyze`
    /// linearises every joint there.
    pub fn nominal_pose_rad(&self) -> Vec<f64> {
        let n = self.joint_count();
        if self.scenario.initial_link_angles_rad.is_empty() {
            vec![0.0; n]
        } else {
            self.scenario.initial_link_angles_rad.clone()
        }
    }

    /// Joint `i` (0-based) of an `[arm]` config as a one-joint config: `[joint]` takes the
    /// `[[arm.joint]]` table's gear ratio, stiffness, rotor inertia and dampings, and
    /// `link_inertia_kgm2`; `[controller]` takes the joint's gains, Q31 time constant and nominal
    /// link inertia `nominal_link_inertia_kgm2` (each absent per-joint key: `[controller]`'s).
    /// Everything else (timing, mode, limits) is this config's. The one place the arm controller
    /// (one `TorqueController` per joint) and `flexjoint analyze` (one 1-DOF loop per joint) make
    /// a joint's paper model. `[joint]`'s link mass and length are left as they are: the caller
    /// says what gravity does to the joint.
    ///
    /// Panics if there is no `[arm]` or no joint `i` (callers hold a validated arm config).
    pub fn arm_joint_config(&self, i: usize, link_inertia_kgm2: f64, nominal_link_inertia_kgm2: f64) -> Config {
        let arm = self.arm.as_ref().expect("arm_joint_config needs a config with [arm]");
        let j = &arm.joints[i];
        let mut c = self.clone();
        c.joint.gear_ratio = j.gear_ratio;
        c.joint.stiffness_nm_per_rad = j.stiffness_nm_per_rad;
        c.joint.motor_inertia_kgm2 = j.motor_inertia_kgm2;
        c.joint.motor_damping_nms_per_rad = j.motor_damping_nms_per_rad;
        c.joint.link_damping_nms_per_rad = j.link_damping_nms_per_rad;
        c.joint.link_inertia_kgm2 = link_inertia_kgm2;
        c.controller.kp = j.kp.unwrap_or(self.controller.kp);
        c.controller.kd_s = j.kd_s.unwrap_or(self.controller.kd_s);
        c.controller.nominal_link_inertia_kgm2 = nominal_link_inertia_kgm2;
        c.controller.q_filter_time_constant_s =
            j.q_filter_time_constant_s.unwrap_or(self.controller.q_filter_time_constant_s);
        c
    }
}

/// Fastest control period a real-time run is expected to keep on ordinary hardware [s] (wake-up
/// latencies of tens of microseconds, docs/REALTIME.md).
const FASTEST_PRACTICAL_PERIOD_S: f64 = 1e-4;

impl Config {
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
                "timing.period_s = {t} s ({:.0} kHz) is faster than a real-time loop can keep on ordinary hardware (wake-up latencies of tens of microseconds): expect most periods missed — a real-time launch that misses more than 10 % of its periods fails",
                1e-3 / t
            ));
        }
        w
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
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key_of(text: &str) -> String {
        match Config::from_toml_str(text, "test") {
            Err(ConfigError::Invalid { key, .. }) => key.to_owned(),
            Err(e) => e.to_string(),
            Ok(_) => panic!("config {text:?} was accepted"),
        }
    }

    #[test]
    fn implausible_settings_are_warned_about_and_the_defaults_are_not() {
        assert!(Config::default().warnings().is_empty(), "{:?}", Config::default().warnings());
        let mut c = Config::default();
        c.joint.stiffness_nm_per_rad = 1e12;
        let w = c.warnings().join("\n");
        assert!(w.contains("plant.integration_step_s") && w.contains("RK4"), "{w}");
        assert!(w.contains("Nyquist"), "{w}");
        let mut c = Config::default();
        c.timing.period_s = 1e-5;
        c.plant.integration_step_s = 1e-6;
        assert!(c.warnings().join("\n").contains("timing.period_s = 0.00001 s (100 kHz)"), "{:?}", c.warnings());
    }

    #[test]
    fn the_zenoh_section_is_validated_naming_the_key() {
        let ok = Config::from_toml_str(
            "[zenoh]\nmode = \"client\"\nlisten = [\"tcp/0.0.0.0:7447\", \"tcp/[::1]:7448\"]\nconnect = [\"tcp/robot-1.lab:7447\"]\ntopics = [\"/joint/sensor\", \"/log\"]",
            "test",
        )
        .unwrap();
        assert_eq!(ok.zenoh.mode, ZenohMode::Client);
        use crate::topics::Topic;
        assert_eq!(ok.zenoh.bridged_topics(), vec![Topic::Sensor, Topic::Log]);
        assert_eq!(Config::default().zenoh.bridged_topics(), Topic::ALL.to_vec());
        for (text, key) in [
            ("listen = [\"udp/0.0.0.0:7447\"]", "zenoh.listen"),
            ("listen = [\"tcp/0.0.0.0\"]", "zenoh.listen"),
            ("listen = [\"tcp/:7447\"]", "zenoh.listen"),
            ("connect = [\"tcp/host:99999\"]", "zenoh.connect"),
            ("connect = [\"tcp/[zz]:1\"]", "zenoh.connect"),
            ("topics = [\"/joint/sensors\"]", "zenoh.topics"),
            ("queue_messages = 0", "zenoh.queue_messages"),
        ] {
            assert_eq!(key_of(&format!("[zenoh]\n{text}")), key, "{text}");
        }
        assert!(key_of("[zenoh]\nmode = \"router\"").contains("unknown variant"));
        // A Zenoh config file is named relative to the config file, and must exist on the host.
        let d = std::env::temp_dir().join(format!("fj-zenoh-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("stack.toml"), "[zenoh]\nconfig_file = \"z.json5\"\n").unwrap();
        let c = Config::from_file(&d.join("stack.toml")).unwrap();
        assert_eq!(c.zenoh.config_file, d.join("z.json5").display().to_string());
        assert!(matches!(c.check_host(), Err(ConfigError::Invalid { key: "zenoh.config_file", .. })));
        std::fs::write(d.join("z.json5"), "{}").unwrap();
        c.check_host().unwrap();
        std::fs::remove_dir_all(&d).unwrap();
    }

    const ARM: &str = "[arm]\nurdf = \"urdf/two-link.urdf\"\n\n[[arm.joint]]\ngear_ratio = 100.0\nstiffness_nm_per_rad = 1e4\nmotor_inertia_kgm2 = 5e-5\n\n[[arm.joint]]\ngear_ratio = 100.0\nstiffness_nm_per_rad = 1e4\nmotor_inertia_kgm2 = 5e-5\nkp = 0.3\n";

    fn arm_key_of(text: &str) -> String {
        match Config::from_toml_str(text, "test") {
            Err(e) => e.key().unwrap_or_else(|| e.to_string()),
            Ok(_) => panic!("config {text:?} was accepted"),
        }
    }

    #[test]
    fn the_arm_table_parses_with_per_joint_defaults_and_no_arm_changes_nothing() {
        let c = Config::from_toml_str(ARM, "t").unwrap();
        let arm = c.arm.as_ref().unwrap();
        assert_eq!((arm.joints.len(), arm.gravity_m_per_s2, arm.tip_link.as_str()), (2, 9.81, ""));
        assert_eq!((arm.joints[0].kp, arm.joints[1].kp), (None, Some(0.3)));
        assert_eq!(arm.joints[0].motor_damping_nms_per_rad, 0.0);
        assert_eq!(c.arm_joints(), 2);
        // Round trip, and the effective config of a 1-DOF file has no arm key at all.
        assert_eq!(Config::from_toml_str(&c.to_toml_string(), "t").unwrap(), c);
        let one = Config::default().to_toml_string();
        assert!(!one.contains("arm") && !one.contains("initial_link_angles"), "{one}");
    }

    #[test]
    fn bad_arm_values_name_the_key_with_the_joint() {
        let with = |joint2: &str| ARM.replace("kp = 0.3\n", joint2);
        let second = |from: &str, to: &str| {
            let at = ARM.rfind(from).unwrap();
            format!("{}{to}{}", &ARM[..at], &ARM[at + from.len()..])
        };
        assert_eq!(arm_key_of(&second("gear_ratio = 100.0", "gear_ratio = -1.0")), "arm.joint[2].gear_ratio");
        assert_eq!(arm_key_of(&with("kd_s = nan\n")), "arm.joint[2].kd_s");
        assert_eq!(arm_key_of(&with("nominal_link_inertia_kgm2 = 0.0\n")), "arm.joint[2].nominal_link_inertia_kgm2");
        assert_eq!(arm_key_of(&with("q_filter_time_constant_s = 1e-4\n")), "arm.joint[2].q_filter_time_constant_s");
        assert_eq!(arm_key_of(&with("link_damping_nms_per_rad = -0.1\n")), "arm.joint[2].link_damping_nms_per_rad");
        assert_eq!(
            arm_key_of(&ARM.replacen("stiffness_nm_per_rad = 1e4", "stiffness_nm_per_rad = 0.0", 1)),
            "arm.joint[1].stiffness_nm_per_rad"
        );
        let e = Config::from_toml_str(&with("gear_ratio = -1.0\n"), "t").unwrap_err().to_string();
        assert!(e.contains("gear_ratio"), "a duplicate key is refused by the parser, naming it: {e}");
        // A missing physical key is named by the parser.
        let e =
            Config::from_toml_str(&ARM.replacen("motor_inertia_kgm2 = 5e-5\n", "", 1), "t").unwrap_err().to_string();
        assert!(e.contains("motor_inertia_kgm2"), "{e}");
        assert_eq!(
            arm_key_of(&format!("{ARM}[scenario]\ninitial_link_angles_rad = [0.1]\n")),
            "scenario.initial_link_angles_rad"
        );
        assert_eq!(arm_key_of(&format!("{ARM}[scenario]\narm_step_joint = 3\n")), "scenario.arm_step_joint");
        assert_eq!(
            arm_key_of(&format!("{ARM}[scenario]\narm_step_joint = 1\narm_scenario = \"free\"\n")),
            "scenario.arm_step_joint"
        );
        // The sensors' noise and resolution apply to every joint of an arm, and are validated as
        // for one joint.
        let noisy = Config::from_toml_str(
            &format!("{ARM}[plant]\ntorque_noise_std_nm = 0.1\nencoder_counts_per_rev = 4096\n"),
            "t",
        );
        assert!(noisy.is_ok(), "{noisy:?}");
        assert_eq!(arm_key_of(&format!("{ARM}[plant]\ntorque_noise_std_nm = -0.1\n")), "plant.torque_noise_std_nm");
        assert_eq!(arm_key_of("[arm]\nurdf = \"a.urdf\"\n"), "arm.joint");
        assert_eq!(arm_key_of(&ARM.replace("urdf = \"urdf/two-link.urdf\"", "urdf = \"\"")), "arm.urdf");
        assert_eq!(arm_key_of(&ARM.replace("[arm]\n", "[arm]\ngravity_m_per_s2 = -9.81\n")), "arm.gravity_m_per_s2");
        // Arm keys without [arm] are refused, not ignored.
        assert_eq!(arm_key_of("[scenario]\ninitial_link_angles_rad = [0.1]"), "scenario.initial_link_angles_rad");
        assert_eq!(arm_key_of("[scenario]\narm_scenario = \"free\""), "scenario.arm_scenario");
        assert_eq!(arm_key_of("[scenario]\narm_step_joint = 1"), "scenario.arm_step_joint");
        let e = Config::from_toml_str(&with("kp = 0.3\nbogus = 1\n"), "t").unwrap_err().to_string();
        assert!(e.contains("bogus"), "{e}");
    }

    #[test]
    fn the_urdf_is_named_relative_to_the_config_file() {
        let d = std::env::temp_dir().join(format!("fj-arm-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("arm.toml"), ARM).unwrap();
        let c = Config::from_file(&d.join("arm.toml")).unwrap();
        assert_eq!(c.arm.unwrap().urdf, d.join("urdf/two-link.urdf").display().to_string());
        std::fs::write(d.join("abs.toml"), ARM.replace("urdf/two-link.urdf", "/x/y.urdf")).unwrap();
        assert_eq!(Config::from_file(&d.join("abs.toml")).unwrap().arm.unwrap().urdf, "/x/y.urdf");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn defaults_are_table_1_and_valid() {
        let c = Config::default();
        c.validate().unwrap();
        assert_eq!(c.joint.stiffness_nm_per_rad, 114_000.0);
        assert_eq!(c.joint.link_mass_kg, 3.6);
        assert_eq!(c.joint.gear_ratio, 300.0);
        assert_eq!(c.joint.link_length_m, 0.5);
        assert_eq!(c.joint.link_inertia_kgm2, 0.2219);
        assert_eq!(c.joint.motor_inertia_kgm2, 0.004);
        assert_eq!(c.joint.motor_damping_nms_per_rad, 0.001);
        assert_eq!(c.joint.gravity_m_per_s2, 9.81);
        assert_eq!(c.controller.nominal_link_inertia_kgm2, 0.2);
        assert_eq!(c.controller.q_filter_time_constant_s, 0.01);
        assert_eq!(c.timing.period_s, 0.001);
        assert_eq!(c.disturbance.amplitude, 40.0);
        assert!((c.disturbance.frequency_rad_per_s - 62.831_853_071_795_86).abs() < 1e-12);
    }

    #[test]
    fn round_trips_through_toml() {
        let c = Config::default();
        let back = Config::from_toml_str(&c.to_toml_string(), "roundtrip").unwrap();
        assert_eq!(c, back);
    }

    #[test]
    fn empty_file_means_defaults() {
        assert_eq!(Config::from_toml_str("", "empty").unwrap(), Config::default());
    }

    #[test]
    fn rejects_negative_stiffness_nan_and_priority() {
        assert_eq!(key_of("[joint]\nstiffness_nm_per_rad = -1.0"), "joint.stiffness_nm_per_rad");
        assert_eq!(key_of("[joint]\nlink_mass_kg = nan"), "joint.link_mass_kg");
        assert_eq!(key_of("[disturbance]\namplitude = inf"), "disturbance.amplitude");
        assert_eq!(key_of("[realtime]\ncontroller_priority = 0"), "realtime.controller_priority");
        assert_eq!(key_of("[realtime]\nplant_priority = 100"), "realtime.plant_priority");
        assert_eq!(key_of("[controller]\nq_filter_time_constant_s = 0.0"), "controller.q_filter_time_constant_s");
        assert_eq!(key_of("[realtime]\ncontroller_cpu = 4096"), "realtime.controller_cpu");
        // The instance name is checked where it is parsed (`InstanceName`): the key, the value and
        // the rule, with the TOML position.
        let e = key_of("instance = \"a/b\"");
        assert!(e.contains("invalid value for `instance`: \"a/b\"") && e.contains("line 1"), "{e}");
        assert_eq!(key_of("[plant]\nintegration_step_s = 3e-4"), "plant.integration_step_s");
        assert_eq!(key_of("[scenario]\ncommand_delay_s = 0.5"), "scenario.command_delay_s");
    }

    #[test]
    fn cpu_dma_latency_key_validated_and_mapped() {
        assert_eq!(Config::default().realtime.cpu_latency_request_us(), Some(0));
        let off = Config::from_toml_str("[realtime]\ncpu_dma_latency_us = -1", "t").unwrap();
        assert_eq!(off.realtime.cpu_latency_request_us(), None);
        let ten = Config::from_toml_str("[realtime]\ncpu_dma_latency_us = 10", "t").unwrap();
        assert_eq!(ten.realtime.cpu_latency_request_us(), Some(10));
        assert_eq!(key_of("[realtime]\ncpu_dma_latency_us = -2"), "realtime.cpu_dma_latency_us");
        assert_eq!(key_of("[realtime]\ncpu_dma_latency_us = 3000000000"), "realtime.cpu_dma_latency_us");
        assert!(key_of("[realtime]\ncpu_dma_latency_us = 1.5").contains("cpu_dma_latency_us"));
    }

    #[test]
    fn priority_above_u8_range_or_above_99_names_the_key() {
        // 120 fits a u8, so it reaches validation; 300 fails in the parser, which names the key too.
        assert_eq!(key_of("[realtime]\ncontroller_priority = 120"), "realtime.controller_priority");
        let msg = key_of("[realtime]\ncontroller_priority = 300");
        assert!(msg.contains("controller_priority"), "{msg}");
    }

    #[test]
    fn rejects_unknown_keys_naming_them() {
        let msg = key_of("[joint]\nstifness = 1.0");
        assert!(msg.contains("stifness"), "{msg}");
        let msg = key_of("bogus = 1");
        assert!(msg.contains("bogus"), "{msg}");
        let msg = key_of("[controller]\nmode = \"pid\"");
        assert!(msg.contains("pid"), "{msg}");
    }

    #[test]
    fn error_message_names_key_value_and_range() {
        let e = Config::from_toml_str("[joint]\ngear_ratio = -3.0", "t").unwrap_err().to_string();
        assert!(e.contains("joint.gear_ratio") && e.contains("-3") && e.contains("> 0"), "{e}");
    }

    #[test]
    fn mode_names_round_trip() {
        for m in ControlMode::ALL {
            assert_eq!(ControlMode::parse(m.as_str()), Some(m));
            // The config spelling is the same name.
            let toml = format!("[controller]\nmode = \"{m}\"");
            assert_eq!(Config::from_toml_str(&toml, "t").unwrap().controller.mode, m);
        }
        assert_eq!(ControlMode::parse("pid"), None);
    }

    #[test]
    fn mode_codes_are_the_schema_constants_and_round_trip() {
        use crate::samples::control_mode;
        let codes: Vec<u64> = ControlMode::ALL.iter().map(|m| m.code()).collect();
        let schema: Vec<u64> = control_mode::DEFS.iter().map(|d| d.value).collect();
        assert_eq!(codes, schema, "every mode has one schema constant, in order");
        for m in ControlMode::ALL {
            assert_eq!(ControlMode::from_code(m.code()), Some(m));
        }
        assert_eq!(ControlMode::from_code(3), None);
    }

    #[cfg(feature = "clap")]
    #[test]
    fn command_line_names_are_the_config_names() {
        use clap::ValueEnum;
        for m in ControlMode::ALL {
            assert_eq!(ControlMode::from_str(m.as_str(), false), Ok(m));
        }
        for r in [Reference::Step, Reference::Tracking] {
            assert_eq!(Reference::from_str(r.as_str(), false), Ok(r));
        }
    }
}

#[cfg(test)]
mod shipped_files {
    use super::*;

    #[test]
    fn paper_toml_is_exactly_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/paper.toml");
        assert_eq!(Config::from_file(&path).unwrap(), Config::default());
    }

    #[test]
    fn sea_toml_changes_only_stiffness_and_gains() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sea.toml");
        let sea = Config::from_file(&path).unwrap();
        let mut expected = Config::default();
        expected.joint.stiffness_nm_per_rad = 114.0;
        expected.controller.kp = 100.0;
        expected.controller.kd_s = 2.0;
        assert_eq!(sea, expected);
    }
}

#[cfg(test)]
mod fuzz {
    //! Mutation fuzzing of the parser: whatever bytes a user (or a broken editor) writes, loading
    //! a config returns Ok or a ConfigError; it never panics. Deterministic (seeded), so a failure
    //! reproduces; 20 000 cases from `config/paper.toml` and `config/sea.toml`.
    use super::*;

    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        fn below(&mut self, n: usize) -> usize {
            (self.next() % n.max(1) as u64) as usize
        }
    }

    const TOKENS: &[&str] = &[
        "nan",
        "inf",
        "-inf",
        "-1",
        "0",
        "1e308",
        "-1e-308",
        "99999999999999999999",
        "\"\"",
        "\"x\"",
        "[",
        "]",
        "[joint]",
        "[[joint]]",
        "=",
        "\n",
        "#",
        "true",
        "{",
        "}",
        "'",
        "\"\"\"",
        "1979-05-27",
        "0x10",
        "+",
        ".",
        "ks = 1",
        "[realtime]\ncontroller_priority = 120",
    ];

    fn mutate(rng: &mut Rng, base: &str) -> String {
        let mut b: Vec<u8> = base.as_bytes().to_vec();
        for _ in 0..1 + rng.below(4) {
            let at = rng.below(b.len() + 1);
            match rng.below(5) {
                0 if !b.is_empty() => {
                    let i = at.min(b.len() - 1);
                    b[i] ^= 1 << rng.below(8); // bit flip (may make invalid UTF-8)
                }
                1 => b.truncate(at),
                2 => {
                    let t = TOKENS[rng.below(TOKENS.len())].as_bytes();
                    b.splice(at..at, t.iter().copied());
                }
                3 if !b.is_empty() => {
                    let end = (at + rng.below(40)).min(b.len());
                    b.drain(at.min(end)..end);
                }
                _ => {
                    let other = rng.below(b.len().max(1));
                    let end = (other + rng.below(30)).min(b.len());
                    let chunk: Vec<u8> = b[other.min(end)..end].to_vec();
                    b.splice(at.min(b.len())..at.min(b.len()), chunk);
                }
            }
        }
        String::from_utf8_lossy(&b).into_owned()
    }

    #[test]
    fn mutated_configs_never_panic() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let bases = [
            std::fs::read_to_string(dir.join("paper.toml")).unwrap(),
            std::fs::read_to_string(dir.join("sea.toml")).unwrap(),
        ];
        let mut rng = Rng(0x5eed);
        let (mut ok, mut rejected) = (0, 0);
        for i in 0..20_000 {
            let text = mutate(&mut rng, &bases[i % 2]);
            match std::panic::catch_unwind(|| Config::from_toml_str(&text, "fuzz")) {
                Ok(Ok(_)) => ok += 1,
                Ok(Err(_)) => rejected += 1,
                Err(_) => panic!("case {i} panicked on:\n{text}"),
            }
        }
        // Both outcomes occur, so the mutations reach the validation as well as the parser.
        assert!(ok > 100 && rejected > 1000, "ok {ok}, rejected {rejected}");
    }
}

#[cfg(test)]
mod every_field {
    use super::*;

    /// Every field of the config, set to a bad value, is refused with a message naming it: floats
    /// get NaN (and, where only positive values make sense, -1), integers -2 (negative, and out of
    /// range of `cpu_dma_latency_us`, whose -1 means "leave alone"), strings and enums a wrong
    /// type.
    #[test]
    fn every_bad_field_is_refused_naming_its_key() {
        let defaults: toml::Table = toml::from_str(&Config::default().to_toml_string()).unwrap();
        let mut checked = 0;
        for (section, value) in &defaults {
            let keys: Vec<(String, toml::Value)> = match value {
                toml::Value::Table(t) => t.iter().map(|(k, v)| (format!("{section}.{k}"), v.clone())).collect(),
                v => vec![(section.clone(), v.clone())],
            };
            for (dotted, v) in keys {
                let bad: Vec<toml::Value> = match v {
                    toml::Value::Float(_) => vec![toml::Value::Float(f64::NAN), toml::Value::Float(f64::INFINITY)],
                    toml::Value::Integer(_) => vec![toml::Value::Integer(-2)],
                    toml::Value::String(_) => vec![toml::Value::Integer(7)],
                    toml::Value::Boolean(_) => vec![toml::Value::String("yes".into())],
                    // Lists of strings (`zenoh.listen`, ...): a list of a wrong type.
                    toml::Value::Array(_) => vec![toml::Value::Array(vec![toml::Value::Integer(7)])],
                    other => panic!("{dotted}: unexpected {other:?}"),
                };
                for b in bad {
                    let mut t = defaults.clone();
                    match dotted.split_once('.') {
                        Some((s, k)) => {
                            t.get_mut(s).unwrap().as_table_mut().unwrap().insert(k.to_owned(), b.clone());
                        }
                        None => {
                            t.insert(dotted.clone(), b.clone());
                        }
                    }
                    let text = toml::to_string(&t).unwrap();
                    let leaf = dotted.rsplit('.').next().unwrap();
                    // Seeds and counts accept any non-negative integer; -2 is a type error there.
                    match Config::from_toml_str(&text, "every_field") {
                        Ok(_) => panic!("{dotted} = {b:?} was accepted"),
                        Err(e) => {
                            let msg = e.to_string();
                            assert!(msg.contains(leaf), "{dotted} = {b:?}: message does not name the key: {msg}");
                        }
                    }
                    checked += 1;
                }
            }
        }
        assert!(checked > 60, "{checked} cases");
    }
}
