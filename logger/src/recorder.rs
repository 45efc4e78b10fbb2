//! The MCAP file of one run: one channel per topic, self-describing schemas, record fields that
//! mean what the spec says, counts and sequence gaps per topic.
//!
//! Times ([`TimeBase`]), all Unix nanoseconds, so Foxglove shows real dates and never mixes 1970
//! with today:
//! - real time: one [`EpochMap`] (CLOCK_REALTIME read once at start + CLOCK_MONOTONIC offsets, in the
//!   metadata `time_base`); every message's header stamp and `publish_time` = its own stamp
//!   (`stamp_ns`, the instant the plant sampled or the controller published), `log_time` = when the
//!   logger received it (the logger drains every 2 ms, so plot by header stamp, not receive time);
//! - lockstep: there is no wall-clock meaning to a sample's time, only the simulated one: header
//!   stamp, `publish_time` and `log_time` = the run's start + tick × period (a sample's tick: its
//!   sensor sequence number), so a 5 s lockstep run spans exactly 5 s; a `/log` line gets the time
//!   of the newest sample recorded before it.
//!
//! `sequence` = the sample's own `seq` (mod 2^32).
//!
//! Chunks: zstd (or lz4/none), `compression_threads(0)` (no zstd worker threads competing with the
//! controller's CPU), closed at `logger.chunk_size_bytes` of uncompressed data. A crashed logger
//! loses at most the open chunk; the complete chunks before it stay readable.

use crate::foxglove_log::{LogEncodeError, LogLine, encode_log, log_message_encoding, log_schema};
use crate::scene::ArmScene;
use crate::schema::{Header, Message, encode_cdr, ros2msg_schema};
use flexjoint_common::clock::EpochMap;
use flexjoint_common::config::{Compression, LoggerParams};
use flexjoint_common::msg::ChannelSpec;
use flexjoint_common::samples::{
    ControllerState, JointSensorSample, LogEvent, MotorCommand, ParameterState, PlantTruth, TimingSummary,
};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, WriteOptions, Writer};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::time::Instant;

/// Name of the MCAP file inside the run directory.
pub const MCAP_FILE: &str = "flexjoint.mcap";

pub use flexjoint_common::topics::{TOPICS, Topic};

pub use flexjoint_common::report::TopicStats;

/// A failure writing the file.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// The file could not be created.
    #[error("cannot create {path}: {source}")]
    Create {
        /// The path.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The MCAP writer failed (disk full, ...).
    #[error("MCAP write failed: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A sample could not be CDR-encoded.
    #[error("CDR encoding failed: {0}")]
    Cdr(#[from] cdr_encoding::Error),
    /// A `/log` line could not be encoded as `foxglove.Log`.
    #[error("foxglove.Log encoding failed: {0}")]
    Log(#[from] LogEncodeError),
}

/// How the file's times are derived from the samples (see the module docs).
#[derive(Debug, Clone, Copy)]
pub enum TimeBase {
    /// Real time: the samples' CLOCK_MONOTONIC stamps on this epoch.
    RealTime(EpochMap),
    /// Lockstep: start + tick × period.
    Lockstep {
        /// Maps the logger's receive times (for the metadata and attachments).
        epoch: EpochMap,
        /// Unix time of tick 0 [ns].
        start_unix_ns: u64,
        /// Control period [ns].
        period_ns: u64,
    },
}

impl TimeBase {
    fn epoch(&self) -> &EpochMap {
        match self {
            TimeBase::RealTime(e) | TimeBase::Lockstep { epoch: e, .. } => e,
        }
    }

    /// What the metadata record `time_base` says about it.
    pub fn describe(&self) -> BTreeMap<String, String> {
        let e = self.epoch();
        let mut m = BTreeMap::from([
            ("monotonic_ref_ns".to_owned(), e.monotonic_ref_ns().to_string()),
            ("unix_ref_ns".to_owned(), e.unix_ref_ns().to_string()),
        ]);
        match self {
            TimeBase::RealTime(_) => {
                m.insert("mode".into(), "real-time".into());
                m.insert(
                    "rule".into(),
                    "header stamp = publish_time = unix_ref_ns + (stamp_ns - monotonic_ref_ns); log_time = receive time on the same map".into(),
                );
            }
            TimeBase::Lockstep { start_unix_ns, period_ns, .. } => {
                m.insert("mode".into(), "lockstep".into());
                m.insert("start_unix_ns".into(), start_unix_ns.to_string());
                m.insert("period_ns".into(), period_ns.to_string());
                m.insert(
                    "rule".into(),
                    "header stamp = publish_time = log_time = start_unix_ns + tick * period_ns (tick = sensor seq)"
                        .into(),
                );
            }
        }
        m
    }
}

/// One message as the file holds it (and as the Zenoh bridge carries it): the CDR or protobuf
/// bytes behind their header, the record's times and sequence number.
#[derive(Debug, Clone, Copy)]
pub struct Encoded<'a> {
    /// The channel.
    pub topic: Topic,
    /// The sample's own `seq` (for `/log`: the line's number in the run).
    pub sequence: u64,
    /// iceoryx2 publisher id: sequence gaps are counted per publisher (`None`: `/log`, whose lines
    /// come from every process and are numbered by the encoder).
    pub publisher: Option<u128>,
    /// The header stamp = MCAP `publish_time` [Unix ns].
    pub publish_time: u64,
    /// MCAP `log_time` [Unix ns]: when the recording process received it (lockstep: = stamp).
    pub log_time: u64,
    /// The message bytes.
    pub data: &'a [u8],
}

/// Turns samples into [`Encoded`] messages under one [`TimeBase`]: what the recorder writes, and
/// what the Zenoh bridge publishes, so a remote file holds the same bytes as the local one.
#[derive(Debug)]
pub struct MessageEncoder {
    time: TimeBase,
    /// Lockstep: the time of the newest sample encoded (a `/log` line's time).
    newest_unix_ns: u64,
    log_lines: u64,
    buf: Vec<u8>,
}

impl MessageEncoder {
    /// An encoder on `time`.
    pub fn new(time: TimeBase) -> Self {
        let newest_unix_ns = match time {
            TimeBase::RealTime(e) => e.unix_ref_ns(),
            TimeBase::Lockstep { start_unix_ns, .. } => start_unix_ns,
        };
        Self { time, newest_unix_ns, log_lines: 0, buf: Vec::with_capacity(256) }
    }

    /// The time base.
    pub fn time_base(&self) -> &TimeBase {
        &self.time
    }

    /// A sample's header stamp and `log_time` [Unix ns] (module docs), received at `recv_ns`.
    pub fn times<T: Message>(&self, sample: &T, recv_ns: u64) -> (u64, u64) {
        match self.time {
            TimeBase::RealTime(e) => (e.to_unix_ns(sample.stamp_ns()), e.to_unix_ns(recv_ns)),
            TimeBase::Lockstep { start_unix_ns, period_ns, .. } => {
                let at = sample.tick().map_or(self.newest_unix_ns, |k| start_unix_ns + k * period_ns);
                (at, at)
            }
        }
    }

    /// One sample: `recv_ns` (CLOCK_MONOTONIC) is when it was received, `publisher` its iceoryx2
    /// publisher id; sequence number, stamp and tick come from the sample.
    pub fn sample<T: Message>(
        &mut self,
        topic: Topic,
        publisher: u128,
        recv_ns: u64,
        sample: &T,
    ) -> Result<Encoded<'_>, RecorderError> {
        let (stamp, log_time) = self.times(sample, recv_ns);
        self.newest_unix_ns = self.newest_unix_ns.max(stamp);
        encode_cdr(&Header::at(stamp), sample, &mut self.buf)?;
        Ok(Encoded {
            topic,
            sequence: sample.seq(),
            publisher: Some(publisher),
            publish_time: stamp,
            log_time,
            data: &self.buf,
        })
    }

    /// One text event for `/log` (`foxglove.Log`, protobuf, the SDK's schema), numbered in order.
    pub fn log(&mut self, e: &LogEvent, recv_ns: u64) -> Result<Encoded<'_>, RecorderError> {
        let (unix, log_time) = match self.time {
            TimeBase::RealTime(ep) => (ep.to_unix_ns(e.stamp_ns), ep.to_unix_ns(recv_ns)),
            TimeBase::Lockstep { .. } => (self.newest_unix_ns, self.newest_unix_ns),
        };
        let line = LogLine {
            unix_ns: unix,
            level: e.level,
            name: e.source_str(),
            message: e.text_str(),
            file: e.file_str(),
            line: e.line,
        };
        encode_log(&line, &mut self.buf)?;
        let sequence = self.log_lines;
        self.log_lines += 1;
        Ok(Encoded { topic: Topic::Log, sequence, publisher: None, publish_time: unix, log_time, data: &self.buf })
    }
}

/// The open MCAP file of a run.
pub struct McapRecorder {
    writer: Writer<BufWriter<File>>,
    encoder: MessageEncoder,
    channels: [u16; TOPICS],
    stats: [TopicStats; TOPICS],
    write_ns: u64,
    writes: u64,
    mirror: Option<Mirror>,
    scene: Option<SceneChannels>,
}

/// An arm's 3D view in the file (`crate::scene`): its two channels and the live view's copy.
struct SceneChannels {
    scene: ArmScene,
    tf: u16,
    geometry: u16,
    mirror: Option<SceneMirror>,
}

/// Sees every 3D-view message right after the file has it (the live view).
pub type SceneMirror = Box<dyn FnMut(usize, u64, &[u8]) + Send>;

/// Sees every message right after it is written to the file: its topic, `log_time` and bytes
/// (the live view, `crate::live`).
pub type Mirror = Box<dyn FnMut(Topic, u64, &[u8]) + Send>;

impl std::fmt::Debug for McapRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapRecorder").field("stats", &self.stats).finish()
    }
}

/// Every channel of a run's record with its schema and encodings, in channel order: what the
/// file declares and the live view serves (one list, so the two cannot differ). The same for any
/// number of joints (the samples carry them all).
pub fn channel_schemas() -> Vec<(Topic, ChannelSpec)> {
    fn ros2<T: Message>(topic: Topic) -> (Topic, ChannelSpec) {
        let spec = ChannelSpec {
            topic: topic.channel().to_owned(),
            schema_name: T::ROS_NAME.to_owned(),
            schema_encoding: "ros2msg".to_owned(),
            schema_data: ros2msg_schema::<T>().into_bytes(),
            message_encoding: "cdr".to_owned(),
        };
        (topic, spec)
    }
    let log = log_schema();
    vec![
        ros2::<JointSensorSample>(Topic::Sensor),
        ros2::<MotorCommand>(Topic::Command),
        ros2::<ControllerState>(Topic::ControllerState),
        ros2::<PlantTruth>(Topic::PlantTruth),
        ros2::<TimingSummary>(Topic::Timing),
        ros2::<ParameterState>(Topic::Parameters),
        (
            Topic::Log,
            ChannelSpec {
                topic: Topic::Log.channel().to_owned(),
                schema_name: log.name,
                schema_encoding: log.encoding,
                schema_data: log.data,
                message_encoding: log_message_encoding(),
            },
        ),
    ]
}

impl McapRecorder {
    /// Create the file and declare every channel with its schema.
    pub fn create(path: &Path, p: &LoggerParams, time: TimeBase) -> Result<Self, RecorderError> {
        // Never two writers on one file, never a previous run's file overwritten: create_new.
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|source| RecorderError::Create { path: path.display().to_string(), source })?;
        // Held while the file is written (released by the kernel when the logger exits, however):
        // `flexjoint report` tells a file being written from one cut short by a crash.
        // SAFETY: flock on the descriptor of a file we own.
        unsafe { libc::flock(std::os::unix::io::AsRawFd::as_raw_fd(&file), libc::LOCK_EX | libc::LOCK_NB) };
        let compression = match p.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        };
        let mut w = WriteOptions::new()
            .compression(compression)
            .chunk_size(Some(p.chunk_size_bytes))
            .compression_threads(0)
            .profile("")
            .library(concat!("flexjoint ", env!("CARGO_PKG_VERSION"), " (mcap 0.26)"))
            .create(BufWriter::with_capacity(1 << 20, file))?;
        let mut channels = [0u16; TOPICS];
        for (topic, c) in channel_schemas() {
            let id = w.add_schema(&c.schema_name, &c.schema_encoding, &c.schema_data)?;
            channels[topic as usize] = w.add_channel(id, &c.topic, &c.message_encoding, &BTreeMap::new())?;
        }
        Ok(Self {
            writer: w,
            encoder: MessageEncoder::new(time),
            channels,
            stats: [TopicStats::default(); TOPICS],
            write_ns: 0,
            writes: 0,
            mirror: None,
            scene: None,
        })
    }

    /// Also write `scene`'s 3D view of the arm (`/tf`, `/arm/scene`, [`crate::scene`]), from the
    /// plant truths and controller states handed to [`Self::plant_truth`] and
    /// [`Self::controller_state`].
    pub fn add_scene(&mut self, scene: ArmScene) -> Result<(), RecorderError> {
        let mut ids = [0u16; 2];
        for (id, c) in ids.iter_mut().zip(crate::scene::channel_specs()) {
            let schema = self.writer.add_schema(&c.schema_name, &c.schema_encoding, &c.schema_data)?;
            *id = self.writer.add_channel(schema, &c.topic, &c.message_encoding, &BTreeMap::new())?;
        }
        self.scene = Some(SceneChannels { scene, tf: ids[0], geometry: ids[1], mirror: None });
        Ok(())
    }

    /// Show every 3D-view message written from now on to `mirror` too: (0 for `/tf`, 1 for
    /// `/arm/scene`, `log_time`, bytes). Nothing without [`Self::add_scene`].
    pub fn mirror_scene_to(&mut self, mirror: SceneMirror) {
        if let Some(s) = self.scene.as_mut() {
            s.mirror = Some(mirror);
        }
    }

    /// A plant truth just recorded (received at `recv_ns`): the 3D view's update, if one is due.
    pub fn plant_truth(&mut self, t: &PlantTruth, recv_ns: u64) -> Result<(), RecorderError> {
        if self.scene.is_none() {
            return Ok(());
        }
        let (stamp, log_time) = self.encoder.times(t, recv_ns);
        self.plant_truth_at(t, stamp, log_time)
    }

    /// [`Self::plant_truth`] for a truth whose record times are known (a remote logger's: the
    /// bridge's header stamp, its own receive time) [Unix ns].
    pub fn plant_truth_at(&mut self, t: &PlantTruth, stamp: u64, log_time: u64) -> Result<(), RecorderError> {
        let Some(s) = self.scene.as_mut() else { return Ok(()) };
        let every = s.scene.every();
        if let Some(m) = s.scene.on_truth(t, stamp) {
            // Numbered by the truth it shows (seq / every): the same in every file of the run,
            // a remote logger's that joined late included.
            let sequence = (t.seq / every) as u32;
            for (k, (channel, data)) in [(s.tf, m.tf), (s.geometry, m.scene)].into_iter().enumerate() {
                let header = MessageHeader { channel_id: channel, sequence, log_time, publish_time: stamp };
                self.writer.write_to_known_channel(&header, data)?;
                if let Some(mirror) = s.mirror.as_mut() {
                    mirror(k, log_time, data);
                }
            }
        }
        Ok(())
    }

    /// A controller state just recorded: the 3D view's tip reference.
    pub fn controller_state(&mut self, c: &ControllerState) {
        if let Some(s) = self.scene.as_mut() {
            s.scene.on_state(c);
        }
    }

    /// Write one sample: `recv_ns` (CLOCK_MONOTONIC) is when the logger got it, `publisher` its
    /// iceoryx2 publisher id (gaps are counted per publisher); sequence number, stamp and tick come
    /// from the sample.
    pub fn record<T: Message>(
        &mut self,
        topic: Topic,
        publisher: u128,
        recv_ns: u64,
        sample: &T,
    ) -> Result<(), RecorderError> {
        let t = Instant::now();
        let m = self.encoder.sample(topic, publisher, recv_ns, sample)?;
        Self::put(&mut self.writer, &self.channels, &m)?;
        self.write_ns += t.elapsed().as_nanos() as u64;
        self.writes += 1;
        after_write(&mut self.stats, &mut self.mirror, &m);
        Ok(())
    }

    /// Write one text event to `/log` (`foxglove.Log`, protobuf, the SDK's schema).
    pub fn log(&mut self, e: &LogEvent, recv_ns: u64) -> Result<(), RecorderError> {
        let mut m = self.encoder.log(e, recv_ns)?;
        // Numbered in this file (a remote file also holds the bridge's lines, numbered by it).
        m.sequence = self.stats[Topic::Log as usize].messages;
        Self::put(&mut self.writer, &self.channels, &m)?;
        after_write(&mut self.stats, &mut self.mirror, &m);
        Ok(())
    }

    /// Write a message encoded elsewhere (the Zenoh bridge's, for the remote logger) as it is.
    pub fn write(&mut self, m: &Encoded<'_>) -> Result<(), RecorderError> {
        let t = Instant::now();
        Self::put(&mut self.writer, &self.channels, m)?;
        if m.topic != Topic::Log {
            self.write_ns += t.elapsed().as_nanos() as u64;
            self.writes += 1;
        }
        after_write(&mut self.stats, &mut self.mirror, m);
        Ok(())
    }

    fn put(
        writer: &mut Writer<BufWriter<File>>,
        channels: &[u16; TOPICS],
        m: &Encoded<'_>,
    ) -> Result<(), RecorderError> {
        let header = MessageHeader {
            channel_id: channels[m.topic as usize],
            sequence: m.sequence as u32,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        writer.write_to_known_channel(&header, m.data)?;
        Ok(())
    }

    /// Show every message written from now on to `mirror` too (after the file has it).
    pub fn mirror_to(&mut self, mirror: Mirror) {
        self.mirror = Some(mirror);
    }

    /// Statistics per topic so far.
    pub fn stats(&self, topic: Topic) -> TopicStats {
        self.stats[topic as usize]
    }

    /// Mean encode + write cost of a 1 kHz-topic message so far [ns].
    pub fn mean_write_ns(&self) -> Option<f64> {
        (self.writes > 0).then(|| self.write_ns as f64 / self.writes as f64)
    }

    /// Unix time [ns] of a CLOCK_MONOTONIC stamp, on this file's epoch.
    pub fn unix_ns(&self, mono_ns: u64) -> u64 {
        self.encoder.time.epoch().to_unix_ns(mono_ns)
    }

    /// Write metadata and attachments, then the summary and indexes, and close the file.
    pub fn finish(
        mut self,
        metadata: Vec<(String, BTreeMap<String, String>)>,
        attachments: Vec<(String, String, Vec<u8>)>,
        end_mono_ns: u64,
    ) -> Result<(), RecorderError> {
        // Metadata and attachments are not allowed inside chunks: writing them closes the open
        // chunk, so they go at the end, after the last message.
        for (name, map) in metadata {
            self.writer.write_metadata(&Metadata { name, metadata: map })?;
        }
        let t = match self.encoder.time {
            TimeBase::RealTime(e) => e.to_unix_ns(end_mono_ns),
            TimeBase::Lockstep { .. } => self.encoder.newest_unix_ns,
        };
        for (name, media_type, data) in attachments {
            self.writer.attach(&Attachment {
                log_time: t,
                create_time: t,
                name,
                media_type,
                data: Cow::Owned(data),
            })?;
        }
        self.writer.finish()?;
        Ok(())
    }
}

/// After the file has a message, and outside the write cost: the statistics and the live view's
/// copy.
fn after_write(stats: &mut [TopicStats; TOPICS], mirror: &mut Option<Mirror>, m: &Encoded<'_>) {
    stats[m.topic as usize].saw(m.sequence, m.publisher);
    if let Some(mirror) = mirror {
        mirror(m.topic, m.log_time, m.data);
    }
}
