//! The sample layouts of every topic: the wire contract between processes.
//!
//! Why here and nowhere else: iceoryx2 records each service's payload type name, size and
//! alignment, and refuses (`IncompatibleTypes`) a port whose type differs. Declaring the structs
//! once, `#[repr(C)]`, with an explicit, versioned `type_name`, makes "the same struct" the same
//! for every process, including a future real joint driver. Change a layout ⇒ bump the `_vN` in
//! its type name; the layout tests in this module pin size, alignment and name.
//!
//! One message set for any number of joints: the paper's joint is N = 1, an arm N joints; every
//! per-joint field is an array of [`MAX_JOINTS`] of which `joint_count` are in use.
//!
//! All fields are 8 bytes wide (u64/f64) so there is no padding to leak or misread.
//! Times: `*_stamp_ns` are CLOCK_MONOTONIC nanoseconds (see [`crate::clock`]); `sim_time_s` is
//! the plant's own time since the start of the scenario.

#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::ZeroCopySend;

// The logged samples are declared with `wire_message!` (crate::msg): struct, iceoryx2 type name and
// `.msg` schema from one declaration; the flag modules with `flag_bits!`, so the schema lists them.

crate::flag_bits! {
    /// Bits of [`JointSensorSample::status`].
    pub mod sensor_status {
        /// The plant's command watchdog fired: the plant is in its safe state (zero motor torque;
        /// an arm's motors braked, docs/FAULTS.md) until commands resume.
        WATCHDOG_SAFE_TORQUE = 1 << 0;
        /// The plant left a safety limit and stopped (zero torque, state frozen).
        SAFETY_STOP = 1 << 1;
        /// The plant rejected the last command (non-finite or out of range) and kept the previous one.
        COMMAND_REJECTED = 1 << 2;
        /// This is the last sample: the plant is shutting down.
        SHUTDOWN = 1 << 3;
    }
}

crate::flag_bits! {
    /// Bits of [`MotorCommand::flags`] and [`ControllerState::flags`].
    pub mod command_flags {
        /// The controller's input was non-finite or out of range: it holds its last safe output.
        INPUT_REJECTED = 1 << 0;
        /// The command was clamped by the controller's torque limit.
        SATURATED = 1 << 1;
        /// The sensor sample was older than the stale bound: zero torque commanded; the plant takes
        /// it as the request for its safe state (the paper's joint: zero torque; an arm: the motor
        /// brakes).
        STALE_SENSOR = 1 << 2;
        /// This is the last command: the controller is shutting down.
        SHUTDOWN = 1 << 3;
    }
}

crate::flag_bits! {
    /// Values of [`MotorCommand::mode`].
    pub mod control_mode {
        /// PD alone (eq. 11).
        MODE_PD = 0;
        /// PD with the disturbance observer.
        MODE_PD_DOB = 1;
        /// PD with the disturbance observer and the static feedforward.
        MODE_PD_DOB_FF = 2;
    }
}

/// Joints a sample has room for: every per-joint field is a fixed array of this length (the
/// zero-copy layout cannot vary), of which the first `joint_count` entries are in use and the rest
/// are zero. The paper's joint is N = 1; a 7-axis arm N = 7. Thirty-two: serde's largest array,
/// and far beyond any serial arm's joint count; configs with more joints are refused when the
/// config is validated. What the capacity costs (a loan of 0.3 to 2.4 KB instead of 48 to 112
/// bytes for one joint) is measured in BENCHMARKS.md ("One stack for N joints"); the record
/// holds only the joints in use (`crate::msg`).
pub const MAX_JOINTS: usize = 32;

/// One value per joint, joint 1 first (entries from `joint_count` on are zero).
pub type PerJoint = [f64; MAX_JOINTS];

/// A [`PerJoint`] array holding `values` (joint 1 first), the rest zero. Panics beyond
/// [`MAX_JOINTS`] values.
pub fn per_joint(values: &[f64]) -> PerJoint {
    let mut a = [0.0; MAX_JOINTS];
    a[..values.len()].copy_from_slice(values);
    a
}

crate::wire_message! {
    /// Sensor sample of the joints (plant or driver → controller, logger), once per period: every
    /// joint's torque sensor and both encoders at one instant.
    #[type_name("flexjoint::JointSensorSample_v2")]
    #[ros(name = "flexjoint_msgs/msg/JointSensorSample", stamp = stamp_ns, tick = seq, joints = joint_count, constants = [sensor_status])]
    pub struct JointSensorSample {
        /// Sequence number, 0 for the first sample of a run, +1 per sample.
        pub seq: u64,
        /// CLOCK_MONOTONIC time the state was sampled [ns].
        pub stamp_ns: u64,
        /// Plant time of the sample since the scenario start [s].
        pub sim_time_s: f64,
        /// Joints N in use (entries 0..N of every per-joint field).
        pub joint_count: u64,
        /// [`sensor_status`] bits (for the whole plant).
        pub status: u64,
        /// Joint torques from the torque sensors, tau_i = K_i (theta_i/n_i - q_i) (eq. 3) [Nm].
        pub tau_nm: PerJoint,
        /// Motor encoder angles theta_i (motor side, before the gear) [rad].
        pub motor_angle_rad: PerJoint,
        /// Motor encoder velocities theta_i' [rad/s].
        pub motor_velocity_rad_s: PerJoint,
        /// Link encoder angles q_i (the paper's joint: 0 = hanging down; an arm: the URDF's joint
        /// angles) [rad].
        pub link_angle_rad: PerJoint,
        /// Link encoder velocities q_i' [rad/s].
        pub link_velocity_rad_s: PerJoint,
    }
}

crate::wire_message! {
    /// Motor torque commands (controller → plant, logger).
    #[type_name("flexjoint::MotorCommand_v2")]
    #[ros(name = "flexjoint_msgs/msg/MotorCommand", stamp = stamp_ns, tick = sensor_seq, joints = joint_count, constants = [command_flags, control_mode])]
    pub struct MotorCommand {
        /// Sequence number of the command, +1 per command.
        pub seq: u64,
        /// `seq` of the sensor sample this command answers.
        pub sensor_seq: u64,
        /// CLOCK_MONOTONIC time of publication [ns].
        pub stamp_ns: u64,
        /// Joints N in use.
        pub joint_count: u64,
        /// The control mode of every joint: 0 = pd, 1 = pd+dob, 2 = pd+dob+ff.
        pub mode: u64,
        /// [`command_flags`] bits, any joint's (SATURATED: at least one joint was clamped).
        pub flags: u64,
        /// Commanded motor torques tau_m,i [Nm].
        pub tau_m_nm: PerJoint,
    }
}

crate::wire_message! {
    /// The controller's internals for logging (controller → logger), once per cycle.
    #[type_name("flexjoint::ControllerState_v3")]
    #[ros(name = "flexjoint_msgs/msg/ControllerState", stamp = stamp_ns, tick = sensor_seq, joints = joint_count, constants = [command_flags])]
    pub struct ControllerState {
        /// Equal to the [`MotorCommand::seq`] published in the same cycle.
        pub seq: u64,
        /// `seq` of the sensor sample used.
        pub sensor_seq: u64,
        /// CLOCK_MONOTONIC time of publication [ns].
        pub stamp_ns: u64,
        /// Joints N in use.
        pub joint_count: u64,
        /// Wake-up latency of this cycle (actual wake - deadline) [ns]; 0 in lockstep.
        pub wake_latency_ns: u64,
        /// Execution time of this cycle (wake - command published) [ns]; 0 in lockstep.
        pub exec_ns: u64,
        /// [`command_flags`] bits, any joint's.
        pub flags: u64,
        /// Desired joint torques tau_d,i [Nm]: the paper's reference, or an arm's gravity g_i(q)
        /// (+ the step on the chosen joint).
        pub tau_d_nm: PerJoint,
        /// Desired joint torque rates tau_d,i' [Nm/s].
        pub tau_d_rate_nm_s: PerJoint,
        /// Measured joint torques tau_i [Nm].
        pub tau_nm: PerJoint,
        /// Joint torque rates tau_i' used by the D term [Nm/s].
        pub tau_rate_nm_s: PerJoint,
        /// Tracking errors e_i = tau_d,i - tau_i [Nm].
        pub e_nm: PerJoint,
        /// PD (+ feedforward) outputs u_i [Nm].
        pub u_nm: PerJoint,
        /// Disturbance estimates d_hat_i (0 without DOB) [Nm].
        pub d_hat_nm: PerJoint,
        /// The gravity compensation this cycle used (0 without an arm model): g_i(q + T q')
        /// predicted from the previous sample, or g_i(q) of this one (`arm.predict_gravity`) [Nm].
        pub gravity_nm: PerJoint,
        /// Commanded motor torques tau_m,i = u_i - d_hat_i, after saturation [Nm].
        pub tau_m_nm: PerJoint,
        /// An arm's tip reference, x in the URDF's root frame: the Cartesian impedance's x_ref, or
        /// the tip of the joint impedance's q_ref (0 without an impedance scenario) [m].
        pub tip_ref_x_m: f64,
        /// Its y [m].
        pub tip_ref_y_m: f64,
        /// Its z [m].
        pub tip_ref_z_m: f64,
    }
}

crate::wire_message! {
    /// Ground truth of the simulated plant for logging (plant → logger), once per period.
    ///
    /// A real joint driver does not publish this topic; everything else it must publish.
    #[type_name("flexjoint::PlantTruth_v3")]
    #[ros(name = "flexjoint_msgs/msg/PlantTruth", stamp = stamp_ns, tick = seq, joints = joint_count, constants = [sensor_status])]
    pub struct PlantTruth {
        /// Equal to the [`JointSensorSample::seq`] published at the same tick.
        pub seq: u64,
        /// CLOCK_MONOTONIC time of the state [ns].
        pub stamp_ns: u64,
        /// Plant time since the scenario start [s].
        pub sim_time_s: f64,
        /// Joints N in use.
        pub joint_count: u64,
        /// [`sensor_status`] bits.
        pub status: u64,
        /// `seq` of the command being applied (u64::MAX before the first one).
        pub cmd_seq: u64,
        /// Loop delay of that command: its arrival - the stamp of the sensor sample it answers [ns].
        pub loop_delay_ns: u64,
        /// Total energy: links (kinetic + gravity), motors, springs [J].
        pub energy_j: f64,
        /// Link angles q_i [rad].
        pub q_rad: PerJoint,
        /// Link velocities q_i' [rad/s].
        pub q_rate_rad_s: PerJoint,
        /// Motor angles theta_i (motor side) [rad].
        pub theta_m_rad: PerJoint,
        /// Motor velocities theta_i' [rad/s].
        pub theta_m_rate_rad_s: PerJoint,
        /// True joint torques K_i (theta_i/n_i - q_i), before sensor noise [Nm].
        pub tau_true_nm: PerJoint,
        /// Motor torques being applied (after the plant's clamp) [Nm].
        pub tau_m_applied_nm: PerJoint,
        /// Load torque on each motor shaft now, rho_m,i(t) (for the paper's `lumped` placement its
        /// motor-torque equivalent) [Nm].
        pub disturbance_nm: PerJoint,
        /// What each joint's DOB estimates: the input-equivalent disturbance d_i of the joint's
        /// nominal plant, tau'' = b (tau_m + d) - a_n tau (docs/PHYSICS.md §4, docs/ARM.md §8):
        /// the load, the motor friction, gravity, the coupling and the inertia error, lumped
        /// [Nm]. Plot d_hat against it.
        pub disturbance_equiv_nm: PerJoint,
        /// Coupling torques on each joint from the other links' motion: sum over k != i of
        /// M_ik(q) q_k'' + (C(q, q') q')_i [Nm] (0 for one joint).
        pub coupling_nm: PerJoint,
        /// An arm's tip: the origin of the tip link's frame, x in the URDF's root frame (0 for the
        /// paper's joint) [m].
        pub tip_x_m: f64,
        /// Its y [m].
        pub tip_y_m: f64,
        /// Its z [m].
        pub tip_z_m: f64,
        /// The force of the `[plant.contact]` plane on the tip, x in the root frame (0 without a
        /// plane or out of contact) [N].
        pub contact_force_x_n: f64,
        /// Its y [N].
        pub contact_force_y_n: f64,
        /// Its z [N].
        pub contact_force_z_n: f64,
    }
}

crate::wire_message! {
    /// Once-per-second timing summary of a real-time process (→ logger, launch's live view).
    #[type_name("flexjoint::TimingSummary_v1")]
    #[ros(name = "flexjoint_msgs/msg/TimingSummary", stamp = stamp_ns, tick = none, joints = none, constants = [])]
    pub struct TimingSummary {
        /// +1 per summary.
        pub seq: u64,
        /// CLOCK_MONOTONIC time of publication [ns].
        pub stamp_ns: u64,
        /// Cycles run so far.
        pub cycles: u64,
        /// Periods skipped because a cycle overran, so far.
        pub missed_periods: u64,
        /// Wake-up latency p50 since start [ns].
        pub wake_p50_ns: u64,
        /// Wake-up latency p99 since start [ns].
        pub wake_p99_ns: u64,
        /// Wake-up latency max since start [ns].
        pub wake_max_ns: u64,
        /// Execution time p99 since start [ns].
        pub exec_p99_ns: u64,
        /// Execution time max since start [ns].
        pub exec_max_ns: u64,
        /// RMS of the tracking error over the last second [Nm].
        pub rms_e_nm: f64,
    }
}

crate::flag_bits! {
    /// Values of [`ParameterState::key`]: which tunable a change was about (`flexjoint_common::params`).
    pub mod param_key {
        /// None (the state published at start).
        KEY_NONE = 0;
        /// `controller.kp`.
        KEY_KP = 1;
        /// `controller.kd_s`.
        KEY_KD_S = 2;
        /// `controller.mode`.
        KEY_MODE = 3;
        /// `controller.q_filter_time_constant_s`.
        KEY_Q_FILTER_TIME_CONSTANT_S = 4;
        /// `scenario.step_nm`.
        KEY_STEP_NM = 5;
        /// `arm.joint[i].kp` (joint i in [`ParameterState::joint`](super::ParameterState::joint)).
        KEY_JOINT_KP = 6;
        /// `arm.joint[i].kd_s`.
        KEY_JOINT_KD_S = 7;
        /// `arm.joint[i].q_filter_time_constant_s`.
        KEY_JOINT_Q_FILTER_TIME_CONSTANT_S = 8;
    }
}

crate::flag_bits! {
    /// Values of [`ParameterState::status`] and [`ParameterReply::status`].
    pub mod param_status {
        /// The values in force (published at the start of the run and once per second; the
        /// request, key and cycle fields then tell the last change applied, if any).
        STATUS_IN_FORCE = 0;
        /// The change was applied (from `applied_cycle` on).
        STATUS_APPLIED = 1;
        /// The change was refused (the reply's message says why); nothing changed.
        STATUS_REJECTED = 2;
    }
}

crate::wire_message! {
    /// The controller's tunable parameters in force (controller → logger, tools), published at the
    /// start of a real-time run, after every applied change, and once per second (so a tool that
    /// joins late reads them within a second) (`/controller/parameters`). The `[controller]` values
    /// (an arm's defaults for the joints without their own), then what each joint runs with.
    #[type_name("flexjoint::ParameterState_v2")]
    #[ros(name = "flexjoint_msgs/msg/ParameterState", stamp = stamp_ns, tick = none, joints = joint_count, constants = [param_key, param_status])]
    pub struct ParameterState {
        /// +1 per state published.
        pub seq: u64,
        /// CLOCK_MONOTONIC time of publication [ns].
        pub stamp_ns: u64,
        /// The request this state answers (0 for the initial state).
        pub request_id: u64,
        /// [`param_status`] of that request.
        pub status: u64,
        /// [`param_key`] of the parameter it changed.
        pub key: u64,
        /// The joint of a per-joint key, 1 ..= N (0: a key of the whole controller).
        pub joint: u64,
        /// The first control cycle that ran with these values: the `seq` of the first
        /// [`MotorCommand`] (and [`ControllerState`]) computed with them.
        pub applied_cycle: u64,
        /// `controller.kp`.
        pub kp: f64,
        /// `controller.kd_s` [s].
        pub kd_s: f64,
        /// `controller.mode` ([`control_mode`] value).
        pub mode: u64,
        /// `controller.q_filter_time_constant_s` [s].
        pub q_filter_time_constant_s: f64,
        /// `scenario.step_nm` [Nm].
        pub step_nm: f64,
        /// Joints N in use.
        pub joint_count: u64,
        /// Kp each joint runs with (`arm.joint[i].kp`, or `controller.kp`).
        pub joint_kp: PerJoint,
        /// Kd each joint runs with [s].
        pub joint_kd_s: PerJoint,
        /// fc of each joint's Q31 filter [s].
        pub joint_q_filter_time_constant_s: PerJoint,
    }
}

/// A parameter value as a tool sends it: a number, or text for the enumerations.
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
            // Out-of-scale magnitudes in exponent form (1e308, not 309 digits).
            ParamValue::Number(v) if *v != 0.0 && v.is_finite() && !(1e-5..1e15).contains(&v.abs()) => {
                write!(f, "{v:e}")
            }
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

/// Bytes of [`ParameterRequest::key`].
pub const PARAM_KEY_LEN: usize = 48;
/// Bytes of [`ParameterRequest::text`].
pub const PARAM_TEXT_LEN: usize = 16;
/// Bytes of [`ParameterReply::message`].
pub const PARAM_MESSAGE_LEN: usize = 232;

/// A request to change one tunable parameter (a tool → the controller). Its outcome is logged (the
/// state and a `/log` line); the request itself is not.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend), type_name("flexjoint::ParameterRequest_v1"))]
#[repr(C)]
pub struct ParameterRequest {
    /// Chosen by the requester; the reply carries it back.
    pub request_id: u64,
    /// 1: the value is `number`; 0: it is `text`.
    pub is_number: u64,
    /// The value, if a number.
    pub number: f64,
    /// The config key, NUL-padded.
    pub key: [u8; PARAM_KEY_LEN],
    /// The value, if text (`controller.mode`), NUL-padded.
    pub text: [u8; PARAM_TEXT_LEN],
}

impl ParameterRequest {
    /// A request; a key or text too long for its field is refused later as unknown or invalid
    /// (it is truncated here at a character boundary).
    pub fn new(request_id: u64, key: &str, value: &ParamValue) -> Self {
        let mut r = Self { request_id, is_number: 0, number: 0.0, key: [0; PARAM_KEY_LEN], text: [0; PARAM_TEXT_LEN] };
        copy_truncated(&mut r.key, key);
        match value {
            ParamValue::Number(v) => (r.is_number, r.number) = (1, *v),
            ParamValue::Text(t) => copy_truncated(&mut r.text, t),
        }
        r
    }
    /// The key as text.
    pub fn key_str(&self) -> &str {
        padded_str(&self.key)
    }
    /// The value.
    pub fn value(&self) -> ParamValue {
        if self.is_number == 1 {
            ParamValue::Number(self.number)
        } else {
            ParamValue::Text(padded_str(&self.text).to_owned())
        }
    }
}

/// The controller's answer to one [`ParameterRequest`] (controller → the requester).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend), type_name("flexjoint::ParameterReply_v1"))]
#[repr(C)]
pub struct ParameterReply {
    /// The request's id.
    pub request_id: u64,
    /// [`param_status`]: applied or rejected.
    pub status: u64,
    /// Applied: the first cycle that ran with the new value (the `seq` of its command).
    pub applied_cycle: u64,
    /// What happened, in words (names the key), NUL-padded.
    pub message: [u8; PARAM_MESSAGE_LEN],
}

impl ParameterReply {
    /// A reply.
    pub fn new(request_id: u64, status: u64, applied_cycle: u64, message: &str) -> Self {
        let mut r = Self { request_id, status, applied_cycle, message: [0; PARAM_MESSAGE_LEN] };
        copy_truncated(&mut r.message, message);
        r
    }
    /// The message as text.
    pub fn message_str(&self) -> &str {
        padded_str(&self.message)
    }
}

/// Severity of a [`LogEvent`]. On the wire ([`LogEvent::level`]) it is its [`code`](Self::code),
/// the number of `foxglove.LogLevel`, so the logger writes it to `/log` unchanged. Ordered by
/// severity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum LogLevel {
    /// Debug.
    Debug,
    /// Info.
    Info,
    /// Warning.
    Warning,
    /// Error.
    Error,
    /// Fatal.
    Fatal,
}

impl LogLevel {
    /// Every level, least severe first.
    pub const ALL: [LogLevel; 5] =
        [LogLevel::Debug, LogLevel::Info, LogLevel::Warning, LogLevel::Error, LogLevel::Fatal];
    /// Its number in [`LogEvent::level`] (`foxglove.LogLevel`; 0 is foxglove's UNKNOWN).
    pub const fn code(self) -> u64 {
        match self {
            LogLevel::Debug => 1,
            LogLevel::Info => 2,
            LogLevel::Warning => 3,
            LogLevel::Error => 4,
            LogLevel::Fatal => 5,
        }
    }
    /// The level of a wire number; None for UNKNOWN (0) and numbers no level has.
    pub fn from_code(code: u64) -> Option<Self> {
        Self::ALL.into_iter().find(|l| l.code() == code)
    }
    /// What a printed event line carries after its source: "WARNING: ", "ERROR: " or nothing
    /// (debug, info). Every printer of events uses it, so a warning reads the same wherever shown.
    pub fn tag(self) -> &'static str {
        match self {
            LogLevel::Warning => "WARNING: ",
            LogLevel::Error | LogLevel::Fatal => "ERROR: ",
            LogLevel::Debug | LogLevel::Info => "",
        }
    }
}

/// Bytes of [`LogEvent::source`].
pub const LOG_SOURCE_LEN: usize = 16;
/// Bytes of [`LogEvent::text`].
pub const LOG_TEXT_LEN: usize = 232;
/// Bytes of [`LogEvent::file`].
pub const LOG_FILE_LEN: usize = 64;

/// A text event (start, stop, fault, refused real-time setting) for the logger's `/log` channel.
/// Published outside the real-time cycle only. Fixed size: text is UTF-8, NUL-padded, truncated at
/// a character boundary.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend), type_name("flexjoint::LogEvent_v2"))]
#[repr(C)]
pub struct LogEvent {
    /// +1 per event of one publisher.
    pub seq: u64,
    /// CLOCK_MONOTONIC time [ns].
    pub stamp_ns: u64,
    /// A [`LogLevel`] as its [`LogLevel::code`] (read it with [`LogEvent::level`]).
    pub level: u64,
    /// Process role, NUL-padded.
    pub source: [u8; LOG_SOURCE_LEN],
    /// Message, NUL-padded.
    pub text: [u8; LOG_TEXT_LEN],
    /// Source file that emitted it (`foxglove.Log.file`), NUL-padded, the end kept if too long.
    pub file: [u8; LOG_FILE_LEN],
    /// Line in that file (`foxglove.Log.line`).
    pub line: u64,
}

impl Default for LogEvent {
    fn default() -> Self {
        Self {
            seq: 0,
            stamp_ns: 0,
            level: 0,
            source: [0; LOG_SOURCE_LEN],
            text: [0; LOG_TEXT_LEN],
            file: [0; LOG_FILE_LEN],
            line: 0,
        }
    }
}

impl LogEvent {
    /// Build an event; `source` and `text` are truncated to fit.
    pub fn new(seq: u64, stamp_ns: u64, level: LogLevel, source: &str, text: &str) -> Self {
        let mut e = Self { seq, stamp_ns, level: level.code(), ..Default::default() };
        copy_truncated(&mut e.source, source);
        copy_truncated(&mut e.text, text);
        e
    }
    /// Its level; None for a number no level has (a foreign or corrupt publisher).
    pub fn level(&self) -> Option<LogLevel> {
        LogLevel::from_code(self.level)
    }
    /// Where in the source it was emitted; a path too long keeps its end (the file name).
    pub fn at(mut self, file: &str, line: u32) -> Self {
        let mut start = file.len().saturating_sub(LOG_FILE_LEN);
        while !file.is_char_boundary(start) {
            start += 1;
        }
        copy_truncated(&mut self.file, &file[start..]);
        self.line = u64::from(line);
        self
    }
    /// The source file as text.
    pub fn file_str(&self) -> &str {
        padded_str(&self.file)
    }
    /// The source as text.
    pub fn source_str(&self) -> &str {
        padded_str(&self.source)
    }
    /// The message as text.
    pub fn text_str(&self) -> &str {
        padded_str(&self.text)
    }
}

fn copy_truncated(dst: &mut [u8], s: &str) {
    let mut n = s.len().min(dst.len());
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    dst[..n].copy_from_slice(&s.as_bytes()[..n]);
}

fn padded_str(b: &[u8]) -> &str {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    // Invalid UTF-8 (a corrupt or foreign sample) shows as the valid prefix, never a panic.
    match std::str::from_utf8(&b[..end]) {
        Ok(s) => s,
        Err(e) => std::str::from_utf8(&b[..e.valid_up_to()]).unwrap_or(""),
    }
}

/// Counts samples lost between consecutive sequence numbers, per publisher: a topic can have more
/// than one (a restarted process whose predecessor is not cleaned yet, a test injector), each with
/// its own numbering. Four fixed slots, no allocation; a sequence number that goes backwards (a
/// publisher that restarted) starts over without counting a gap.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SeqGaps {
    slots: [Option<(u128, u64)>; 4],
    next: usize,
    gaps: u64,
}

impl SeqGaps {
    /// Note a sample `seq` from publisher `publisher` (iceoryx2's unique publisher id).
    #[inline]
    pub fn saw(&mut self, publisher: u128, seq: u64) {
        for slot in self.slots.iter_mut().flatten() {
            if slot.0 == publisher {
                // (saturating: a publisher at seq u64::MAX must not overflow the count)
                self.gaps = self.gaps.saturating_add(seq.saturating_sub(slot.1.saturating_add(1)));
                slot.1 = seq;
                return;
            }
        }
        self.slots[self.next] = Some((publisher, seq));
        self.next = (self.next + 1) % self.slots.len();
    }
    /// Samples lost so far.
    pub fn gaps(&self) -> u64 {
        self.gaps
    }
}

/// One source per input: a receiver takes the samples of the first publisher it hears and refuses
/// those of any other while that one is connected (the plant: one commander per actuator; the
/// controller: one plant per controller). When the accepted publisher is gone (a process restarted
/// after a crash: its dead port is removed when the new node is created), the next publisher is
/// accepted. No allocation; `connected` is asked only about the accepted publisher, and only when
/// a sample of another one arrives.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SolePublisher {
    accepted: Option<u128>,
    /// Samples refused from a second publisher.
    pub foreign: u64,
}

impl SolePublisher {
    /// Whether a sample of `publisher` is taken; `connected` tells whether a publisher id is
    /// still connected (see the type's docs).
    #[inline]
    pub fn admits(&mut self, publisher: u128, connected: impl Fn(u128) -> bool) -> bool {
        match self.accepted {
            Some(a) if a == publisher => true,
            Some(a) if connected(a) => {
                self.foreign += 1;
                false
            }
            _ => {
                self.accepted = Some(publisher);
                true
            }
        }
    }
}

/// Validation of values that cross a process boundary: a receiver never acts on a sample that
/// fails it (NaN, infinities, or physically absurd magnitudes).
pub trait SampleCheck {
    /// True if every value is finite and inside its plausible range.
    fn is_plausible(&self) -> bool;
}

/// Magnitudes beyond which a sample is rejected as corrupt, whatever the config.
pub mod plausible {
    /// |tau| [Nm].
    pub const TORQUE_NM: f64 = 1e6;
    /// |angle| [rad] (motor side: n times the link's range).
    pub const ANGLE_RAD: f64 = 1e6;
    /// |velocity| [rad/s].
    pub const VELOCITY_RAD_S: f64 = 1e6;
}

impl JointSensorSample {
    /// [`Self::status`] as typed bits.
    pub const fn status_bits(&self) -> sensor_status::Bits {
        sensor_status::Bits(self.status)
    }
    /// Joints in use, capped at the arrays' length (a corrupt count never indexes out of bounds).
    pub fn joints(&self) -> usize {
        (self.joint_count as usize).min(MAX_JOINTS)
    }
}

impl PlantTruth {
    /// [`Self::status`] as typed bits.
    pub const fn status_bits(&self) -> sensor_status::Bits {
        sensor_status::Bits(self.status)
    }
    /// Joints in use, capped at the arrays' length.
    pub fn joints(&self) -> usize {
        (self.joint_count as usize).min(MAX_JOINTS)
    }
}

impl MotorCommand {
    /// [`Self::flags`] as typed bits.
    pub const fn flag_bits(&self) -> command_flags::Bits {
        command_flags::Bits(self.flags)
    }
    /// Joints in use, capped at the arrays' length.
    pub fn joints(&self) -> usize {
        (self.joint_count as usize).min(MAX_JOINTS)
    }
}

impl ControllerState {
    /// [`Self::flags`] as typed bits.
    pub const fn flag_bits(&self) -> command_flags::Bits {
        command_flags::Bits(self.flags)
    }
    /// Joints in use, capped at the arrays' length.
    pub fn joints(&self) -> usize {
        (self.joint_count as usize).min(MAX_JOINTS)
    }
}

/// Every value of the joints in use within `bound` (false for NaN: `abs() <= x` is false).
fn within(v: &PerJoint, n: usize, bound: f64) -> bool {
    v[..n].iter().all(|x| x.abs() <= bound)
}

impl SampleCheck for JointSensorSample {
    fn is_plausible(&self) -> bool {
        use plausible::*;
        let n = self.joints();
        (1..=MAX_JOINTS as u64).contains(&self.joint_count)
            && self.sim_time_s.is_finite()
            && within(&self.tau_nm, n, TORQUE_NM)
            && within(&self.motor_angle_rad, n, ANGLE_RAD)
            && within(&self.link_angle_rad, n, ANGLE_RAD)
            && within(&self.motor_velocity_rad_s, n, VELOCITY_RAD_S)
            && within(&self.link_velocity_rad_s, n, VELOCITY_RAD_S)
    }
}

impl SampleCheck for MotorCommand {
    fn is_plausible(&self) -> bool {
        (1..=MAX_JOINTS as u64).contains(&self.joint_count)
            && within(&self.tau_m_nm, self.joints(), plausible::TORQUE_NM)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, size_of};

    #[test]
    fn layouts_are_pinned() {
        const J: usize = 8 * MAX_JOINTS;
        assert_eq!((size_of::<JointSensorSample>(), align_of::<JointSensorSample>()), (40 + 5 * J, 8));
        assert_eq!((size_of::<MotorCommand>(), align_of::<MotorCommand>()), (48 + J, 8));
        // v3 (issue #28): + the tip reference (3 f64) / the tip and the contact force (6 f64).
        assert_eq!((size_of::<ControllerState>(), align_of::<ControllerState>()), (56 + 9 * J + 24, 8));
        assert_eq!((size_of::<PlantTruth>(), align_of::<PlantTruth>()), (64 + 9 * J + 48, 8));
        assert_eq!((size_of::<TimingSummary>(), align_of::<TimingSummary>()), (80, 8));
        assert_eq!((size_of::<ParameterState>(), align_of::<ParameterState>()), (104 + 3 * J, 8));
    }

    #[test]
    fn samples_check_only_the_joints_in_use() {
        let mut s = JointSensorSample { joint_count: 2, ..Default::default() };
        s.tau_nm[5] = f64::NAN; // beyond joint_count: not looked at
        assert!(s.is_plausible());
        s.tau_nm[1] = f64::NAN;
        assert!(!s.is_plausible());
        let bad_count = JointSensorSample { joint_count: MAX_JOINTS as u64 + 1, ..Default::default() };
        assert!(!bad_count.is_plausible() && bad_count.joints() == MAX_JOINTS);
        assert!(!JointSensorSample::default().is_plausible(), "no joints");
        let mut c = MotorCommand { joint_count: 7, ..Default::default() };
        assert!(c.is_plausible());
        c.tau_m_nm[6] = f64::INFINITY;
        assert!(!c.is_plausible());
        assert!(!MotorCommand::default().is_plausible(), "no joints");
    }

    #[test]
    fn field_offsets_match_the_documented_order() {
        const J: usize = 8 * MAX_JOINTS;
        assert_eq!(std::mem::offset_of!(JointSensorSample, status), 32);
        assert_eq!(std::mem::offset_of!(JointSensorSample, tau_nm), 40);
        assert_eq!(std::mem::offset_of!(JointSensorSample, link_velocity_rad_s), 40 + 4 * J);
        assert_eq!(std::mem::offset_of!(MotorCommand, tau_m_nm), 48);
        assert_eq!(std::mem::offset_of!(ControllerState, tau_m_nm), 56 + 8 * J);
    }

    #[test]
    fn gaps_are_counted_per_publisher() {
        let mut g = SeqGaps::default();
        for (p, seq) in [(1, 0), (1, 1), (2, 7), (1, 2), (2, 8), (1, 5), (2, 9)] {
            g.saw(p, seq);
        }
        assert_eq!(g.gaps(), 2, "1: 2 -> 5 lost 3 and 4; 2 interleaved without gaps");
        g.saw(1, 0); // restarted publisher
        g.saw(1, 1);
        assert_eq!(g.gaps(), 2);
        // The end of the sequence space: no overflow panic, no bogus gap count.
        g.saw(3, u64::MAX - 1);
        g.saw(3, u64::MAX);
        g.saw(3, u64::MAX);
        g.saw(3, 0);
        assert_eq!(g.gaps(), 2);
    }

    #[test]
    fn log_levels_are_foxglove_numbers_ordered_by_severity() {
        let codes: Vec<u64> = LogLevel::ALL.iter().map(|l| l.code()).collect();
        assert_eq!(codes, [1, 2, 3, 4, 5], "foxglove.LogLevel DEBUG..FATAL");
        for l in LogLevel::ALL {
            assert_eq!(LogLevel::from_code(l.code()), Some(l));
            let e = LogEvent::new(0, 0, l, "t", "x");
            assert_eq!((e.level, e.level()), (l.code(), Some(l)));
        }
        assert_eq!(LogLevel::from_code(0), None, "foxglove UNKNOWN");
        assert_eq!(LogLevel::from_code(6), None);
        assert!(LogLevel::ALL.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(
            [LogLevel::Info.tag(), LogLevel::Warning.tag(), LogLevel::Fatal.tag()],
            ["", "WARNING: ", "ERROR: "]
        );
    }

    #[test]
    fn log_event_text_is_truncated_at_a_char_boundary() {
        let e = LogEvent::new(1, 2, LogLevel::Warning, "controller", &"é".repeat(200))
            .at(&format!("{}/controller/src/process.rs", "x".repeat(100)), 42);
        assert_eq!((e.file_str().len(), e.line), (LOG_FILE_LEN, 42));
        assert!(e.file_str().ends_with("/controller/src/process.rs"));
        assert_eq!(e.source_str(), "controller");
        assert!(e.text_str().len() <= LOG_TEXT_LEN && e.text_str().chars().all(|c| c == 'é'));
        assert_eq!(e.text_str().len(), 232);
        let mut bad = e;
        bad.text[0] = 0xff;
        assert_eq!(bad.text_str(), "");
    }

    #[test]
    fn implausible_samples_are_rejected() {
        let ok = JointSensorSample { joint_count: 1, ..Default::default() };
        assert!(ok.is_plausible());
        for bad in [
            JointSensorSample { tau_nm: per_joint(&[f64::NAN]), ..ok },
            JointSensorSample { link_angle_rad: per_joint(&[f64::INFINITY]), ..ok },
            JointSensorSample { motor_velocity_rad_s: per_joint(&[-1e9]), ..ok },
            JointSensorSample { sim_time_s: f64::NAN, ..ok },
        ] {
            assert!(!bad.is_plausible(), "{bad:?}");
        }
        let cmd = |t: f64| MotorCommand { joint_count: 1, tau_m_nm: per_joint(&[t]), ..Default::default() };
        assert!(cmd(0.5).is_plausible());
        assert!(!cmd(f64::NAN).is_plausible());
        assert!(!cmd(f64::NEG_INFINITY).is_plausible());
    }
}
