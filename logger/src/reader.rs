//! Reading a recorded run back (`flexjoint report`): counts and sequence gaps per channel, every
//! joint's tracking metrics with the same definitions as `flexjoint simulate` (one
//! [`TrackingAccumulator`] per joint, fed as the controller feeds its own), and the timing figures
//! the processes attached.
//!
//! Robustness: a file that is not MCAP, is cut short (a crashed logger) or has corrupt records
//! gives a [`ReadError`] that says which, never a panic (`tests/report.rs` feeds it truncated,
//! garbage and mutated files).

use crate::recorder::MCAP_FILE;
use crate::recorder::Topic;
use flexjoint_common::config::Config;
use flexjoint_common::metrics::{TrackingAccumulator, TrackingMetrics};
use flexjoint_common::report::{self, ControllerReport, PlantReport};
use flexjoint_common::samples::{ControllerState, JointSensorSample, PerJoint, PlantTruth, command_flags};
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// What a recorded run contains.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// The file read.
    pub path: String,
    /// Per channel: messages, sequence range, gaps (by sequence number per channel).
    pub channels: BTreeMap<String, ChannelSummary>,
    /// Joints N of the run (1: the paper's joint).
    pub joints: usize,
    /// Tracking metrics over the recorded controller states, with the run's own config, of the
    /// joint the controller's summary follows (an arm's stepped joint, else joint 1), as in the
    /// launch report.
    pub metrics: TrackingMetrics,
    /// Every joint's tracking metrics, joint 1 first (empty in an arm's scenario `free`: no
    /// control law).
    pub joint_metrics: Vec<TrackingMetrics>,
    /// The controller's and the plant's reports, as attached to the file (timing percentiles,
    /// counters, real-time settings), if present.
    pub controller_report: Option<ControllerReport>,
    /// See `controller_report`.
    pub plant_report: Option<PlantReport>,
    /// Names of the attachments (e.g. the `.hgrm` histograms).
    pub attachments: Vec<String>,
    /// The metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// An arm's tip (issue #28): its tracking of the controller's tip reference and the contact
    /// force, from `/plant/truth` and `/controller/state` (None: the paper's joint, or no
    /// impedance scenario, or no plant truth in the file).
    pub tip: Option<TipSummary>,
    /// Messages of a flexjoint channel that do not decode as its schema: counted per channel
    /// (`ChannelSummary::undecodable`), left out of the metrics, and the first
    /// [`MAX_UNDECODABLE_LISTED`] named here. One bad message does not make the rest of a run
    /// unreadable (issue #25 item 4).
    pub undecodable: Vec<UndecodableMessage>,
}

/// A message that does not decode as its channel's schema.
#[derive(Debug, Clone, Serialize)]
pub struct UndecodableMessage {
    /// Channel.
    pub topic: String,
    /// Message number on that channel (0 = its first).
    pub index: u64,
    /// Its MCAP sequence number.
    pub sequence: u32,
    /// Its MCAP log time [ns].
    pub log_time_ns: u64,
    /// The decoder's message.
    pub detail: String,
}

/// How many undecodable messages a summary names (all are counted).
pub const MAX_UNDECODABLE_LISTED: usize = 20;

/// An arm's tip over a recorded run: the true tip (`/plant/truth.tip_*_m`) against the
/// controller's reference for the same sensor sample (`/controller/state.tip_ref_*_m`), over the
/// metrics window, and the contact plane's force.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct TipSummary {
    /// Samples compared (t >= the metrics window's start).
    pub samples: u64,
    /// RMS of |tip − reference| [m].
    pub rms_error_m: f64,
    /// max |tip − reference| [m].
    pub max_error_m: f64,
    /// |tip − reference| at the last sample [m].
    pub final_error_m: f64,
    /// max |contact force| over the whole run [N].
    pub max_contact_force_n: f64,
    /// |contact force| at the last sample [N].
    pub final_contact_force_n: f64,
}

/// The join of plant truths (time, tip, force) with the controller states' tip references of the
/// same sensor sample, whichever comes first in the file, in bounded memory (entries more than
/// [`JOIN_WINDOW`] behind the newest are dropped).
#[derive(Default)]
struct TipJoin {
    truth: BTreeMap<u64, (f64, [f64; 3], f64)>,
    refs: BTreeMap<u64, [f64; 3]>,
    newest: u64,
    /// The sensor seq of the newest sample compared (the "final" values are its).
    last: Option<u64>,
    sum_sq: f64,
    summary: TipSummary,
}

impl TipJoin {
    fn truth(&mut self, t: &PlantTruth) {
        let f = [t.contact_force_x_n, t.contact_force_y_n, t.contact_force_z_n];
        let force = f.iter().map(|x| x * x).sum::<f64>().sqrt();
        self.summary.max_contact_force_n = self.summary.max_contact_force_n.max(force);
        let entry = (t.sim_time_s, [t.tip_x_m, t.tip_y_m, t.tip_z_m], force);
        match self.refs.remove(&t.seq) {
            Some(r) => self.compare(t.seq, entry, r),
            None => {
                self.truth.insert(t.seq, entry);
            }
        }
        self.prune(t.seq);
    }

    fn state(&mut self, s: &ControllerState) {
        let r = [s.tip_ref_x_m, s.tip_ref_y_m, s.tip_ref_z_m];
        match self.truth.remove(&s.sensor_seq) {
            Some(entry) => self.compare(s.sensor_seq, entry, r),
            None => {
                self.refs.insert(s.sensor_seq, r);
            }
        }
        self.prune(s.sensor_seq);
    }

    fn compare(&mut self, seq: u64, (t, tip, force): (f64, [f64; 3], f64), r: [f64; 3]) {
        if t < flexjoint_common::metrics::WINDOW_START_S - flexjoint_common::metrics::WINDOW_TOLERANCE_S {
            return;
        }
        let e = tip.iter().zip(r).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
        let m = &mut self.summary;
        m.samples += 1;
        self.sum_sq += e * e;
        m.max_error_m = m.max_error_m.max(e);
        if self.last.is_none_or(|l| seq > l) {
            self.last = Some(seq);
            (m.final_error_m, m.final_contact_force_n) = (e, force);
        }
    }

    fn prune(&mut self, seq: u64) {
        self.newest = self.newest.max(seq);
        if self.truth.len() + self.refs.len() > 4 * JOIN_WINDOW as usize {
            let low = self.newest.saturating_sub(JOIN_WINDOW);
            self.truth = self.truth.split_off(&low);
            self.refs = self.refs.split_off(&low);
        }
    }

    fn finish(mut self) -> Option<TipSummary> {
        if self.summary.samples == 0 {
            return None;
        }
        self.summary.rms_error_m = (self.sum_sq / self.summary.samples as f64).sqrt();
        Some(self.summary)
    }
}

/// One channel of a recorded run.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct ChannelSummary {
    /// Messages.
    pub messages: u64,
    /// First sequence number.
    pub first_seq: Option<u32>,
    /// Last sequence number.
    pub last_seq: Option<u32>,
    /// Missing sequence numbers between consecutive messages.
    pub gaps: u64,
    /// Messages that do not decode as the channel's schema (skipped; see `RunSummary::undecodable`).
    pub undecodable: u64,
}

/// One control sample of a recorded run, for figures (`flexjoint report --plot`): the
/// controller's state of that cycle (every joint's tau_d, tau, d_hat, tau_m, ...) and what the
/// plant's truth says each joint's DOB should estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceRow {
    /// Scenario time: the sim time of the sensor sample the controller used [s].
    pub t_s: f64,
    /// The controller's state of that cycle (its first `joint_count` joints are the run's).
    pub state: ControllerState,
    /// The input-equivalent disturbance of each joint at that sensor sample
    /// (`PlantTruth.disturbance_equiv_nm`) [Nm]; NaN where the run has no plant truth (a real
    /// joint driver).
    pub d_nm: PerJoint,
}

/// Why a file cannot be reported on.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A device, pipe or directory, not a file (`/dev/zero` would be read forever).
    #[error("{0} is not a regular file: give a run's .mcap file or its run directory")]
    NotAFile(String),
    /// The logger is still writing it (it holds the file's lock).
    #[error("{0} is still being written (its logger is running): report on it once the run has ended")]
    BeingWritten(String),
    /// Not an MCAP file at all.
    #[error("{0} is not an MCAP file (no MCAP magic at its start)")]
    NotMcap(String),
    /// No summary section: the file was cut short (a crashed logger) or never finished.
    #[error(
        "{0} has no summary section: it was cut short (crashed logger?). Recover it first: `pymcap-cli recover FILE -o fixed.mcap` (docs/LOGGING.md)"
    )]
    NoSummary(String),
    /// A record is corrupt or the file is truncated inside its data.
    #[error("{path} is damaged: {detail}")]
    Corrupt {
        /// The file.
        path: String,
        /// What the MCAP reader said.
        detail: String,
    },
    /// The file holds no flexjoint run (no `run_config` metadata).
    #[error("{0} holds no flexjoint run config (metadata `run_config`); was it written by `flexjoint logger`?")]
    NotFlexjoint(String),
}

/// Largest uncompressed chunk accepted [bytes].
const MAX_CHUNK_BYTES: u64 = 128 * 1024 * 1024;

/// The MCAP file of a run given either the file or its run directory.
pub fn resolve(path: &Path) -> PathBuf {
    if path.is_dir() { path.join(MCAP_FILE) } else { path.to_path_buf() }
}

/// Decode a flexjoint message of the record (CDR behind its header) as `T`.
pub fn decode<T: serde::de::DeserializeOwned>(data: &[u8]) -> Result<T, String> {
    crate::schema::decode_cdr(data).map(|(_stamp, v)| v)
}

/// Read a run's summary.
pub fn read_run(path: &Path) -> Result<RunSummary, ReadError> {
    read(path, false).map(|(summary, _)| summary)
}

/// Read a run's summary and its per-sample trace (one row per control sample, in the
/// controller's order; stale-sensor cycles, rejected inputs and samples whose sensor message is
/// missing left out: the samples the metrics count).
pub fn read_run_trace(path: &Path) -> Result<(RunSummary, Vec<TraceRow>), ReadError> {
    read(path, true)
}

/// The file open for reading, and its size, if it is a regular file that no logger is writing.
fn open_file(path: &Path, name: &str) -> Result<(File, u64), ReadError> {
    use std::os::unix::io::AsRawFd;
    let io = |source| ReadError::Io { path: name.to_owned(), source };
    // Opened without blocking (a FIFO's open would wait for a writer), then checked on the
    // descriptor itself.
    let (f, m) = match flexjoint_files::open_regular(path) {
        Ok(x) => x,
        Err(e) if e.kind() == std::io::ErrorKind::InvalidInput => return Err(ReadError::NotAFile(name.to_owned())),
        Err(e) => return Err(io(e)),
    };
    // SAFETY: flock on the descriptor of a file we opened; released when it is closed.
    if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_SH | libc::LOCK_NB) } != 0 {
        return Err(ReadError::BeingWritten(name.to_owned()));
    }
    Ok((f, m.len()))
}

/// `length` bytes of the file from `offset`, which must lie inside it (an index of a corrupt file
/// may point anywhere) and be at most one chunk long.
fn read_at(f: &mut File, size: u64, offset: u64, length: u64, name: &str) -> Result<Vec<u8>, ReadError> {
    let inside = offset.checked_add(length).is_some_and(|end| end <= size) && length <= MAX_CHUNK_BYTES;
    if !inside {
        return Err(ReadError::Corrupt {
            path: name.to_owned(),
            detail: format!("an index points to {length} bytes at {offset}, outside the {size}-byte file"),
        });
    }
    let io = |source| ReadError::Io { path: name.to_owned(), source };
    f.seek(SeekFrom::Start(offset)).map_err(io)?;
    let mut buf = vec![0; length as usize];
    f.read_exact(&mut buf).map_err(io)?;
    Ok(buf)
}

/// How far (in sensor sequence numbers) a controller state may be from its sensor sample and
/// plant truth in the file: the logger's buffers hold 1 s; 10 s of margin at 1 kHz.
const JOIN_WINDOW: u64 = 10_000;

/// The join of controller states with the sim time (sensor) and the input-equivalent
/// disturbances (truth) of the sensor sample each used, in bounded memory: entries more than
/// [`JOIN_WINDOW`] behind are dropped, states are emitted in the controller's order as soon as
/// their partners are known.
struct Join {
    want_truth: bool,
    sensors: BTreeMap<u64, f64>,
    truth: BTreeMap<u64, PerJoint>,
    newest_sensor: u64,
    newest_truth: u64,
    pending: VecDeque<ControllerState>,
}

impl Join {
    fn new(want_truth: bool) -> Self {
        Self {
            want_truth,
            sensors: BTreeMap::new(),
            truth: BTreeMap::new(),
            newest_sensor: 0,
            newest_truth: 0,
            pending: VecDeque::new(),
        }
    }

    fn sensor(&mut self, seq: u64, sim_time_s: f64) {
        self.sensors.insert(seq, sim_time_s);
        self.newest_sensor = self.newest_sensor.max(seq);
    }

    fn truth(&mut self, seq: u64, d: PerJoint) {
        if self.want_truth {
            self.truth.insert(seq, d);
            self.newest_truth = self.newest_truth.max(seq);
        }
    }

    /// Hand every state whose partners are known (or will not come: `done`, or the window passed)
    /// to `joined` with its sensor sample's sim time and its truth (NaN when not wanted or not in
    /// the file).
    fn emit(&mut self, done: bool, mut joined: impl FnMut(&ControllerState, f64, &PerJoint)) {
        const NO_TRUTH: PerJoint = [f64::NAN; flexjoint_common::samples::MAX_JOINTS];
        while let Some(s) = self.pending.front() {
            let k = s.sensor_seq;
            let gone = |newest: u64| done || newest > k.saturating_add(JOIN_WINDOW);
            let Some(&t) = self.sensors.get(&k) else {
                if gone(self.newest_sensor) {
                    self.pending.pop_front(); // its sensor sample is not in the file
                    continue;
                }
                break;
            };
            let d = match self.truth.get(&k) {
                Some(d) => *d,
                None if !self.want_truth || gone(self.newest_truth) => NO_TRUTH,
                None => break,
            };
            joined(s, t, &d);
            self.pending.pop_front();
        }
        if self.sensors.len() + self.truth.len() > 4 * JOIN_WINDOW as usize {
            let low = self.pending.front().map_or(self.newest_sensor, |s| s.sensor_seq).saturating_sub(JOIN_WINDOW);
            self.sensors = self.sensors.split_off(&low);
            self.truth = self.truth.split_off(&low);
        }
    }
}

/// A joined state's use: every joint's metrics and, when wanted, the trace row.
fn sample_into<'a>(
    want_trace: bool,
    accs: &'a mut [TrackingAccumulator],
    trace: &'a mut Vec<TraceRow>,
) -> impl FnMut(&ControllerState, f64, &PerJoint) + 'a {
    move |s, t, d| {
        for (i, a) in accs.iter_mut().enumerate() {
            a.push(t, s.e_nm[i], s.tau_m_nm[i]);
        }
        if want_trace {
            trace.push(TraceRow { t_s: t, state: *s, d_nm: *d });
        }
    }
}

/// A finished run file, opened for reading: its summary, metadata and attachments read (by their
/// indexes), its run config parsed; the messages are read by [`RunFile::for_each_message`], from
/// the file in pieces — never the whole file in memory. What `report` and `replay` read from.
pub struct RunFile {
    /// The file's name, for messages.
    pub name: String,
    f: File,
    summary: mcap::Summary,
    /// The metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// The run's config (metadata `run_config`).
    pub cfg: Config,
    /// The attachments.
    pub attachments: Vec<mcap::Attachment<'static>>,
}

impl RunFile {
    /// Open the run at `path` (its `.mcap`, or its run directory).
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let path = resolve(path);
        let name = path.display().to_string();
        let (mut f, size) = open_file(&path, &name)?;
        if size < 8 || read_at(&mut f, size, 0, 8, &name)? != mcap::MAGIC {
            return Err(ReadError::NotMcap(name));
        }
        if size < 16 || read_at(&mut f, size, size - 8, 8, &name)? != mcap::MAGIC {
            return Err(ReadError::NoSummary(name)); // a finished file ends with the magic too
        }
        let corrupt = |e: mcap::McapError| ReadError::Corrupt { path: name.clone(), detail: e.to_string() };
        let io = |source| ReadError::Io { path: name.clone(), source };
        let mut sr = mcap::sans_io::SummaryReader::new_with_options(
            mcap::sans_io::SummaryReaderOptions::default()
                .with_file_size(size)
                .with_record_length_limit(MAX_CHUNK_BYTES as usize),
        );
        while let Some(event) = sr.next_event() {
            match event.map_err(corrupt)? {
                mcap::sans_io::SummaryReadEvent::ReadRequest(need) => {
                    let n = f.read(sr.insert(need)).map_err(io)?;
                    sr.notify_read(n);
                }
                mcap::sans_io::SummaryReadEvent::SeekRequest(to) => {
                    let pos = f.seek(to).map_err(io)?;
                    sr.notify_seeked(pos);
                }
            }
        }
        let summary = sr.finish().ok_or_else(|| ReadError::NoSummary(name.clone()))?;

        let mut metadata = BTreeMap::new();
        for idx in &summary.metadata_indexes {
            let region = read_at(&mut f, size, idx.offset, idx.length, &name)?;
            let m = mcap::read::metadata(&region, &mcap::records::MetadataIndex { offset: 0, ..idx.clone() })
                .map_err(corrupt)?;
            metadata.insert(m.name, m.metadata);
        }
        let toml = metadata
            .get("run_config")
            .and_then(|m| m.get("toml"))
            .ok_or_else(|| ReadError::NotFlexjoint(name.clone()))?;
        let cfg = Config::from_toml_str(toml, "run_config metadata").map_err(|e| ReadError::Corrupt {
            path: name.clone(),
            detail: format!("its run_config is invalid: {e}"),
        })?;
        let mut attachments = Vec::new();
        for idx in &summary.attachment_indexes {
            let region = read_at(&mut f, size, idx.offset, idx.length, &name)?;
            let a = mcap::read::attachment(&region, &mcap::records::AttachmentIndex { offset: 0, ..idx.clone() })
                .map_err(corrupt)?;
            attachments.push(mcap::Attachment { data: std::borrow::Cow::Owned(a.data.into_owned()), ..a });
        }
        Ok(Self { name, f, summary, metadata, cfg, attachments })
    }

    /// The channels and schemas the file declares (by channel id).
    pub fn channels(&self) -> &std::collections::HashMap<u16, std::sync::Arc<mcap::Channel<'static>>> {
        &self.summary.channels
    }

    /// Every message, in file order: `visit(topic, header, data)`, data as recorded (CDR for
    /// flexjoint's channels: [`decode`]).
    pub fn for_each_message(
        &mut self,
        mut visit: impl FnMut(&str, &mcap::records::MessageHeader, &[u8]) -> Result<(), ReadError>,
    ) -> Result<(), ReadError> {
        let name = self.name.clone();
        let corrupt = |e: mcap::McapError| ReadError::Corrupt { path: name.clone(), detail: e.to_string() };
        let io = |source| ReadError::Io { path: name.clone(), source };
        // The bounded reader: record and chunk lengths are capped and every chunk's CRC is checked
        // before any record in it is parsed. With the default MessageStream, a corrupt length
        // inside a chunk made the decompressor reserve an absurd buffer and abort the process
        // (found by the fuzz test in tests/report.rs).
        let opts = mcap::sans_io::LinearReaderOptions::default()
            .with_record_length_limit(MAX_CHUNK_BYTES as usize)
            .with_prevalidate_chunk_crcs(true);
        let mut reader = mcap::sans_io::LinearReader::new_with_options(opts);
        self.f.seek(SeekFrom::Start(0)).map_err(io)?;
        while let Some(event) = reader.next_event() {
            let (opcode, data) = match event.map_err(corrupt)? {
                mcap::sans_io::LinearReadEvent::ReadRequest(need) => {
                    let n = self.f.read(reader.insert(need)).map_err(io)?;
                    reader.notify_read(n);
                    continue;
                }
                mcap::sans_io::LinearReadEvent::Record { data, opcode } => (opcode, data),
            };
            if opcode != mcap::records::op::MESSAGE {
                continue;
            }
            let mcap::records::Record::Message { header, data } = mcap::parse_record(opcode, data).map_err(corrupt)?
            else {
                continue;
            };
            let Some(channel) = self.summary.channels.get(&header.channel_id) else {
                return Err(ReadError::Corrupt {
                    path: name.clone(),
                    detail: format!(
                        "a message refers to channel {} which the summary does not declare",
                        header.channel_id
                    ),
                });
            };
            visit(&channel.topic, &header, &data)?;
        }
        Ok(())
    }
}

/// Read a run: the summary, metadata and attachments ([`RunFile`]), then every message once.
fn read(path: &Path, want_trace: bool) -> Result<(RunSummary, Vec<TraceRow>), ReadError> {
    let mut file = RunFile::open(path)?;
    let cfg = file.cfg.clone();
    let mut attachments = Vec::new();
    let (mut controller_report, mut plant_report) = (None, None);
    for a in &file.attachments {
        match a.name.as_str() {
            report::CONTROLLER_REPORT => controller_report = serde_json::from_slice(&a.data).ok(),
            report::PLANT_REPORT => plant_report = serde_json::from_slice(&a.data).ok(),
            _ => {}
        }
        attachments.push(a.name.clone());
    }

    // Every control sample, in the controller's order, joined with the sensor time (and truth) of
    // the sample it used: the logger drains topics one after the other, so a controller state can
    // precede its sensor sample in the file. One accumulator per joint, fed as the controller
    // feeds its own (none when no control law runs: an arm's scenario `free`).
    let mut join = Join::new(want_trace);
    let tips = cfg.scenario.arm_scenario.joint_impedance() || cfg.scenario.arm_scenario.cartesian_impedance();
    let mut tip = TipJoin::default();
    let mut trace = Vec::new();
    let joints = cfg.joint_count();
    let controlled = cfg.runs_control_law();
    let mut accs: Vec<TrackingAccumulator> =
        (0..if controlled { joints } else { 0 }).map(|_| TrackingAccumulator::for_run(&cfg)).collect();
    let mut channels: BTreeMap<String, ChannelSummary> = BTreeMap::new();
    let mut undecodable = Vec::new();
    file.for_each_message(|topic, header, data| {
        let sequence = header.sequence;
        let c = channels.entry(topic.to_owned()).or_default();
        if let Some(last) = c.last_seq {
            // Forward jumps are lost samples (mod 2^32); a jump backwards is a restarted publisher.
            let missing = sequence.wrapping_sub(last).wrapping_sub(1);
            if missing < u32::MAX / 2 {
                c.gaps += u64::from(missing);
            }
        }
        c.first_seq.get_or_insert(sequence);
        c.last_seq = Some(sequence);
        c.messages += 1;
        let index = c.messages - 1;
        let mut bad = |detail: String| {
            c.undecodable += 1;
            if undecodable.len() < MAX_UNDECODABLE_LISTED {
                undecodable.push(UndecodableMessage {
                    topic: topic.to_owned(),
                    index,
                    sequence,
                    log_time_ns: header.log_time,
                    detail,
                });
            }
        };
        if topic == Topic::Sensor.channel() {
            match decode::<JointSensorSample>(data) {
                Ok(s) => join.sensor(s.seq, s.sim_time_s),
                Err(e) => bad(e),
            }
        } else if topic == Topic::ControllerState.channel() {
            match decode::<ControllerState>(data) {
                // Neither stale-sensor cycles (zero torque, no measurement) nor rejected inputs
                // (the last output held) are control samples.
                Ok(s) if controlled && s.flags & (command_flags::STALE_SENSOR | command_flags::INPUT_REJECTED) == 0 => {
                    if tips {
                        tip.state(&s);
                    }
                    join.pending.push_back(s)
                }
                Ok(_) => {}
                Err(e) => bad(e),
            }
        } else if topic == Topic::PlantTruth.channel() {
            match decode::<PlantTruth>(data) {
                Ok(s) => {
                    if tips {
                        tip.truth(&s);
                    }
                    if want_trace {
                        join.truth(s.seq, s.disturbance_equiv_nm);
                    }
                }
                Err(e) => bad(e),
            }
        } else if topic == Topic::Command.channel()
            && let Err(e) = decode::<flexjoint_common::samples::MotorCommand>(data)
        {
            bad(e);
        }
        join.emit(false, sample_into(want_trace, &mut accs, &mut trace));
        Ok(())
    })?;
    join.emit(true, sample_into(want_trace, &mut accs, &mut trace));
    // The /log channel's sequence numbers are the logger's own count; gaps are meaningless there.
    if let Some(c) = channels.get_mut(Topic::Log.channel()) {
        c.gaps = 0;
    }
    let joint_metrics: Vec<TrackingMetrics> = accs.iter().map(TrackingAccumulator::finish).collect();
    let metadata = std::mem::take(&mut file.metadata);
    let run = RunSummary {
        path: file.name.clone(),
        joints,
        channels,
        // The joint the controller's own summary follows (`Config::summary_joint`).
        metrics: joint_metrics.get(cfg.summary_joint()).copied().unwrap_or_default(),
        joint_metrics,
        controller_report,
        plant_report,
        attachments,
        metadata,
        tip: tip.finish(),
        undecodable,
    };
    Ok((run, trace))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_join_pairs_states_with_later_sensor_samples_in_order_in_bounded_memory() {
        let mut join = Join::new(true);
        let mut accs = [TrackingAccumulator::new(flexjoint_common::metrics::MetricsSpec {
            tone_rad_s: 0.0,
            tracking_rad_s: 0.0,
            is_step: false,
            period_s: 1e-3,
        })];
        let mut trace = Vec::new();
        let n = 200_000u64;
        for k in 0..n {
            // The state of sample k reaches the file before its sensor sample and truth.
            join.pending.push_back(ControllerState { sensor_seq: k, joint_count: 1, ..Default::default() });
            join.emit(false, sample_into(true, &mut accs, &mut trace));
            join.sensor(k, k as f64 * 1e-3);
            join.truth(k, flexjoint_common::samples::per_joint(&[-(k as f64)]));
            join.emit(false, sample_into(true, &mut accs, &mut trace));
            assert!(join.sensors.len() + join.truth.len() <= 4 * JOIN_WINDOW as usize + 2);
        }
        // A state whose sensor sample never comes is dropped once the window has passed.
        join.pending.push_back(ControllerState { sensor_seq: n + 5, ..Default::default() });
        join.emit(true, sample_into(true, &mut accs, &mut trace));
        assert_eq!(trace.len() as u64, n);
        assert!(trace.iter().enumerate().all(|(k, r)| r.t_s == k as f64 * 1e-3 && r.d_nm[0] == -(k as f64)));
        assert!(join.pending.is_empty());
    }
}
