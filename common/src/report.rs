//! Every process report, typed once: the nodes write them as JSON into the run directory
//! (`controller_report.json`, `plant_report.json`, `logger_report.json`), and `launch`, `report`,
//! `bench` and the logger's metadata read them back as these same structs.
//!
//! Why one place: a report read back by string key prints "-" when a field is renamed, without an
//! error; read as a struct it fails to parse, loudly, in the tests. The launch report reuses the
//! parts ([`ControllerTiming`], [`PlantTiming`], [`Logged`], [`RtSettings`]) that each process
//! report flattens into its own JSON, so the keys of `launch --json` (docs/LAUNCH.md) are the
//! processes' keys by construction.

use crate::metrics::TrackingMetrics;
use crate::samples::SeqGaps;
use crate::timing::Percentiles;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;

/// The controller's report file in the run directory.
pub const CONTROLLER_REPORT: &str = "controller_report.json";
/// The plant's report file in the run directory.
pub const PLANT_REPORT: &str = "plant_report.json";
/// The logger's report file in the run directory.
pub const LOGGER_REPORT: &str = "logger_report.json";
/// The Zenoh bridge's report in a run directory.
pub const BRIDGE_REPORT: &str = "bridge_report.json";

/// How a run keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RunMode {
    /// On CLOCK_MONOTONIC at the configured period, like hardware.
    #[serde(rename = "real-time")]
    RealTime,
    /// Sample by sample, no wall clock: deterministic, faster than real time.
    #[serde(rename = "lockstep")]
    Lockstep,
}

impl RunMode {
    /// The mode of a run started with or without `--lockstep`.
    pub fn of(lockstep: bool) -> Self {
        if lockstep { Self::Lockstep } else { Self::RealTime }
    }
    /// As written in reports: "real-time" or "lockstep".
    pub fn as_str(self) -> &'static str {
        match self {
            Self::RealTime => "real-time",
            Self::Lockstep => "lockstep",
        }
    }
}

impl fmt::Display for RunMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The CPU latency (PM QoS) request of a process, as reported (`cpu_latency` in the process
/// reports, `launch --json` and the MCAP metadata).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CpuLatencyState {
    /// Limit asked for [us] (None = left alone, as configured).
    pub requested_us: Option<u32>,
    /// The request is held (written, and kept open for the whole run).
    pub held: bool,
    /// The kernel's effective system-wide limit read back after the request [us]: the minimum of
    /// every holder's request (None if it could not be read).
    pub effective_us: Option<i32>,
}

/// The real-time settings a process obtained, as every report carries them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RtSettings {
    /// In words (`SCHED_FIFO 80, pinned to CPU 1, memory locked, …`).
    pub rt: String,
    /// SCHED_FIFO obtained.
    #[serde(default)]
    pub fifo: bool,
    /// The loop thread is pinned.
    #[serde(default)]
    pub pinned: bool,
    /// Memory is locked.
    #[serde(default)]
    pub memory_locked: bool,
    /// The CPU latency (PM QoS) request held for the run.
    pub cpu_latency: CpuLatencyState,
    /// Settings refused by the OS (empty = all granted).
    pub rt_refusals: Vec<String>,
}

impl RtSettings {
    /// A lockstep run asks for no real-time settings.
    pub fn lockstep() -> Self {
        Self { rt: "lockstep (no real-time settings)".to_owned(), ..Default::default() }
    }
}

/// Why the controller's run ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerEnd {
    /// The plant's last sample carried SHUTDOWN (scenario over, or the plant was stopped).
    PlantShutdown,
    /// A termination signal arrived (its number); a SHUTDOWN command was sent to the plant.
    Signal(i32),
    /// `max_cycles` reached.
    CycleLimit,
    /// The plant stopped publishing mid-run without a SHUTDOWN sample, for this many seconds
    /// (it died or hangs); the controller commanded zero torque meanwhile. A failed run.
    PlantSilent(f64),
    /// Samples of a second sensor publisher (a second plant, a driver started twice) arrived while
    /// the plant the controller follows was connected: refused, never used, and the run ended with
    /// a SHUTDOWN command (one plant per controller; the controller cannot tell which stream is
    /// the joint's). A failed run.
    SecondSensorSource,
}

/// The controller's loop counters and histograms (also `controller_timing` of `launch --json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ControllerTiming {
    /// Cycles run.
    pub cycles: u64,
    /// Commands published (taken by iceoryx2; a computed command whose loan or send failed is in
    /// `publish_failures` instead).
    pub commands: u64,
    /// Periods skipped because a cycle (or a wake-up) was late.
    pub missed_periods: u64,
    /// Cycles whose wake → publish exceeded one period.
    pub overruns: u64,
    /// Samples that arrived after the wake-up, inside the wait window (the plant was late).
    pub late_samples: u64,
    /// Wake-ups with no new sensor sample even after the wait window (no command sent).
    pub cycles_without_new_sample: u64,
    /// Gaps in the received sensor sequence numbers.
    pub sensor_seq_gaps: u64,
    /// Sensor samples rejected as implausible.
    pub rejected_samples: u64,
    /// Sensor samples refused from a second publisher (one plant per controller; the first ends
    /// the run, [`ControllerEnd::SecondSensorSource`]).
    #[serde(default)]
    pub sensor_samples_from_second_publisher: u64,
    /// Loans, sends or notifications that iceoryx2 refused inside the loop (0 in a healthy run).
    pub publish_failures: u64,
    /// Wake-up latency: actual wake − deadline [ns].
    pub wake_latency: Percentiles,
    /// Period: wake − previous wake [ns].
    pub period: Percentiles,
    /// Execution time: wake → command published, without a wait for a late sample [ns].
    pub exec: Percentiles,
    /// Sensor age: command published − stamp of the sample used [ns].
    pub sensor_age: Percentiles,
}

/// What the controller reports at exit (`controller_report.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerReport {
    /// Real time or lockstep.
    pub mode: RunMode,
    /// Why it ended.
    pub end: ControllerEnd,
    /// Control mode (`pd`, `pd+dob`, `pd+dob+ff`).
    pub control_mode: String,
    /// Counters and histograms.
    #[serde(flatten)]
    pub timing: ControllerTiming,
    /// Cycles that commanded zero torque because the sensor was stale (`sensor_timeout_s`).
    pub stale_cycles: u64,
    /// Per-cycle records the companion thread fell too far behind to take (live view only;
    /// the histograms of this report are complete).
    pub summary_records_dropped: u64,
    /// Tracking metrics (same definitions as `flexjoint simulate`); for an arm, those of its
    /// chosen joint (`scenario.arm_step_joint`, else joint 1).
    pub metrics: TrackingMetrics,
    /// Every joint's tracking metrics, joint 1 first (empty when no control law runs: an arm's
    /// scenario `free`).
    #[serde(default)]
    pub joints: Vec<TrackingMetrics>,
    /// Real-time settings obtained.
    #[serde(flatten)]
    pub rt: RtSettings,
    /// Linux thread id of the loop.
    pub tid: i64,
    /// The latest wake-up of the run and when (real time; absent from older reports).
    #[serde(default)]
    pub worst_wake: TimingEvent,
    /// The longest run of consecutive missed periods and when it began (real time).
    #[serde(default)]
    pub longest_stall: TimingEvent,
    /// Commands with a joint at its motor torque limit (`SATURATED`).
    #[serde(default)]
    pub saturated_commands: u64,
    /// Live retunes applied (a retuned run is not its config's run: its tracking is not compared).
    #[serde(default)]
    pub retunes: u64,
    /// What the host did with each CPU over the controller's run (`/proc/stat`, read before and
    /// after the loop): the hypervisor's steal and the idle time.
    #[serde(default)]
    pub host_cpu: Vec<crate::cpu_time::CpuShare>,
}

/// One moment of a run's timing: how large and when.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TimingEvent {
    /// How large: a wake-up latency [ns], or a stall's missed periods.
    pub size: u64,
    /// When, from the plant's first sample [s] (None if it never happened).
    pub at_s: Option<f64>,
}

/// Why the plant's run ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlantEnd {
    /// `scenario.duration_s` reached.
    ScenarioComplete,
    /// A termination signal (its number).
    Signal(i32),
    /// The controller's command carried SHUTDOWN.
    ControllerShutdown,
    /// A safety limit was exceeded (the reason); zero torque, state frozen.
    SafetyStop(String),
}

/// The plant's counters and loop delay (also `plant_timing` of `launch --json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantTiming {
    /// Sensor samples published.
    pub samples_published: u64,
    /// Commands applied.
    pub commands_applied: u64,
    /// Commands rejected (implausible, or from a second commander).
    pub commands_rejected: u64,
    /// Loans, sends or notifications that iceoryx2 refused inside the loop.
    pub publish_failures: u64,
    /// Ticks skipped because the plant woke too late (the state is integrated through them).
    pub missed_ticks: u64,
    /// Gaps in the received command sequence numbers.
    pub command_seq_gaps: u64,
    /// Loop delay: command arrival − stamp of the sample it answers [ns].
    pub loop_delay: Percentiles,
    /// Why it ended.
    pub end: PlantEnd,
}

/// What the plant reports at exit (`plant_report.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantReport {
    /// Real time or lockstep.
    pub mode: RunMode,
    /// Counters, loop delay, end.
    #[serde(flatten)]
    pub timing: PlantTiming,
    /// Commands rejected because another publisher than the accepted controller sent them.
    pub commands_from_second_publisher: u64,
    /// Times the command watchdog switched to zero torque.
    pub watchdog_trips: u64,
    /// Longest stretch of watchdog safe torque [ms].
    pub longest_watchdog_safe_torque_ms: f64,
    /// Largest |applied motor torque| [Nm].
    pub max_abs_applied_torque_nm: f64,
    /// Tick wake-up latency: wake − tick deadline [ns].
    pub tick_latency: Percentiles,
    /// Real-time settings obtained.
    #[serde(flatten)]
    pub rt: RtSettings,
}

/// Count, sequence range and gaps of one MCAP channel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TopicStats {
    /// Messages written.
    pub messages: u64,
    /// Samples missing between consecutive sequence numbers (lost before the logger saw them).
    pub gaps: u64,
    /// First sequence number.
    pub first_seq: Option<u64>,
    /// Last sequence number.
    pub last_seq: Option<u64>,
    /// Samples of this channel that are not in the file: the sequence gaps, plus the samples its
    /// first publisher sent before the first one recorded (`first_seq`: a logger started or
    /// restarted after the run began). The run's loss, as launch reports it.
    pub lost: u64,
    #[serde(skip)]
    per_publisher: SeqGaps,
}

impl TopicStats {
    /// Note one message `seq`; `publisher` (iceoryx2's id) for samples whose sequence is counted.
    pub fn saw(&mut self, seq: u64, publisher: Option<u128>) {
        if let Some(p) = publisher {
            self.per_publisher.saw(p, seq);
            self.gaps = self.per_publisher.gaps();
        }
        self.first_seq.get_or_insert(seq);
        self.last_seq = Some(seq);
        self.messages += 1;
        if publisher.is_some() {
            self.lost = self.gaps + self.first_seq.unwrap_or(0);
        }
    }
}

/// What the record holds (also `logged` of `launch --json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Logged {
    /// Per channel: messages, gaps, sequence range, loss.
    pub topics: BTreeMap<String, TopicStats>,
    /// File size [bytes].
    pub file_bytes: u64,
    /// Mean encode + write cost per 1 kHz-topic message [ns].
    pub mean_write_ns: Option<f64>,
    /// File size per hour of recording at this rate [MB/h].
    pub mb_per_hour: f64,
    /// The live view, if served: its address, messages sent and dropped, connections, changes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub live: Option<LiveStats>,
}

/// What the live view (`--live`) did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LiveStats {
    /// The address served (`ws://` + this).
    pub address: String,
    /// Messages handed to the SDK for at least one subscribed client.
    pub sent: u64,
    /// Messages dropped because the logger → feed queue was full (the file has them all).
    pub dropped: u64,
    /// Client connections accepted.
    pub connections: u64,
    /// Connections closed at once because the live view already kept its limit of them
    /// (`flexjoint_live::DEFAULT_MAX_CLIENTS`).
    #[serde(default)]
    pub closed_over_limit: u64,
    /// That limit: connections kept at once.
    #[serde(default)]
    pub max_clients: u64,
    /// Parameter changes applied and refused through the live view.
    pub tuning: TuningCounts,
}

/// Counters of the live tuning.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TuningCounts {
    /// Changes the controller applied.
    pub applied: u64,
    /// Changes refused (by the controller, or here when no request could carry them).
    pub refused: u64,
}

impl Logged {
    /// The channels with lost samples.
    pub fn lost(&self) -> Vec<(String, u64)> {
        self.topics.iter().filter(|(_, t)| t.lost > 0).map(|(k, t)| (k.clone(), t.lost)).collect()
    }
}

/// What the logger reports at exit (`logger_report.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoggerReport {
    /// The file written.
    pub path: String,
    /// What it holds.
    #[serde(flatten)]
    pub logged: Logged,
    /// Recording time [s].
    pub duration_s: f64,
    /// Why it ended.
    pub end: String,
    /// A remote logger's account of what it refused (absent for a local logger).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remote: Option<RemoteReceipt>,
    /// The config's figures the file's verdict was judged with (absent: a logger that judged
    /// none, a remote one or one of an older version); `launch` reuses them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub verdict_figures: Option<crate::verdict::ConfigFigures>,
}

/// What a remote logger received under the run's keys but did not record.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RemoteReceipt {
    /// Messages whose attachment or payload was not understood (skipped).
    pub malformed: u64,
    /// Messages not sent by the bridge the run's description came from (by Zenoh's source info):
    /// refused, never in the file.
    pub foreign: u64,
}

/// One channel through the Zenoh bridge.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct BridgedTopic {
    /// Messages the bridge received from iceoryx2.
    pub received: u64,
    /// Messages handed to Zenoh.
    pub published: u64,
    /// Messages dropped because the bridge's queue to the network was full (a slow or vanished
    /// remote side): never waited for, counted here.
    pub dropped: u64,
}

/// What the Zenoh bridge reports at exit (`bridge_report.json`, `bridge` of `launch --json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BridgeReport {
    /// Where it listened / what it connected to.
    pub endpoints: String,
    /// Per bridged channel.
    pub topics: BTreeMap<String, BridgedTopic>,
    /// Times a remote subscriber appeared (0 -> some).
    pub remote_joined: u64,
    /// Times the last remote subscriber went away (some -> 0).
    pub remote_left: u64,
    /// Parameter changes asked over Zenoh and forwarded to the controller.
    pub param_requests: u64,
    /// Whether the end of the run was published.
    pub end_sent: bool,
    /// CPU time of the whole bridge process, Zenoh's threads included (user + system,
    /// `getrusage`) [s]: its cost, next to `duration_s`.
    pub cpu_s: f64,
    /// Run time [s].
    pub duration_s: f64,
    /// Why it ended.
    pub end: String,
}

impl BridgeReport {
    /// Messages dropped on every channel.
    pub fn dropped(&self) -> u64 {
        self.topics.values().map(|t| t.dropped).sum()
    }
}

/// Why a report could not be read back.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// It is not this report (a field renamed, a truncated file).
    #[error("{path} is not a valid report: {source}")]
    Parse {
        /// The file.
        path: String,
        /// Why.
        source: serde_json::Error,
    },
}

/// Read one report file back as its struct.
pub fn read<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> Result<T, ReportError> {
    let p = || path.display().to_string();
    let text = flexjoint_files::read_bounded(path, flexjoint_files::MAX_REPORT_BYTES)
        .map_err(|source| ReportError::Read { path: p(), source })?;
    serde_json::from_slice(&text).map_err(|source| ReportError::Parse { path: p(), source })
}

/// Read a report file of a run directory back if it is there; a file that is there but does not
/// parse is an error.
pub fn read_in<T: serde::de::DeserializeOwned>(dir: &std::path::Path, file: &str) -> Result<Option<T>, ReportError> {
    let path = dir.join(file);
    if !path.exists() {
        return Ok(None);
    }
    read(&path).map(Some)
}
