//! The MCAP file of one run: one channel per topic, self-describing schemas, record fields that
//! mean what the spec says, counts and sequence gaps per topic.
//!
//! Record fields: `sequence` = the sample's own `seq` (mod 2^32), `publish_time` = the sample's
//! stamp, `log_time` = when the logger received it. All times are Unix nanoseconds from one
//! [`EpochMap`] (CLOCK_REALTIME read once at start + CLOCK_MONOTONIC offsets), so Foxglove shows real
//! dates and never mixes 1970 with today.
//!
//! Chunks: zstd (or lz4/none), `compression_threads(0)` (no zstd worker threads competing with the
//! controller's CPU), closed at `logger.chunk_size_bytes` of uncompressed data. A crashed logger
//! loses at most the open chunk; the complete chunks before it stay readable.

use crate::schema::{FOXGLOVE_LOG_JSON_SCHEMA, encode_cdr, foxglove_log_json, ros2msg_schema};
use flexjoint_common::clock::EpochMap;
use flexjoint_common::config::{Compression, LoggerParams};
use flexjoint_common::samples::{ControllerState, JointSensorSample, MotorCommand, PlantTruth, SeqGaps, TimingSummary};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, WriteOptions, Writer};
use serde::Serialize;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::time::Instant;

/// The recorded topics, in channel order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// `/joint/sensor`.
    Sensor = 0,
    /// `/motor/command`.
    Command = 1,
    /// `/controller/state`.
    ControllerState = 2,
    /// `/plant/truth`.
    PlantTruth = 3,
    /// `/controller/timing`.
    Timing = 4,
    /// `/log`.
    Log = 5,
}

/// Number of channels.
pub const TOPICS: usize = 6;

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; TOPICS] =
        [Topic::Sensor, Topic::Command, Topic::ControllerState, Topic::PlantTruth, Topic::Timing, Topic::Log];

    /// The MCAP channel (topic) name.
    pub fn channel(self) -> &'static str {
        match self {
            Topic::Sensor => "/joint/sensor",
            Topic::Command => "/motor/command",
            Topic::ControllerState => "/controller/state",
            Topic::PlantTruth => "/plant/truth",
            Topic::Timing => "/controller/timing",
            Topic::Log => "/log",
        }
    }
}

/// Count, sequence range and gaps of one channel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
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
    fn saw(&mut self, seq: u64, publisher: Option<u128>) {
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
}

/// The open MCAP file of a run.
pub struct McapRecorder {
    writer: Writer<BufWriter<File>>,
    epoch: EpochMap,
    channels: [u16; TOPICS],
    stats: [TopicStats; TOPICS],
    buf: Vec<u8>,
    write_ns: u64,
    writes: u64,
}

impl std::fmt::Debug for McapRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapRecorder").field("stats", &self.stats).finish()
    }
}

fn schema_and_channel(
    w: &mut Writer<BufWriter<File>>,
    name: &str,
    schema: &str,
    topic: Topic,
) -> Result<u16, RecorderError> {
    let id = w.add_schema(name, "ros2msg", schema.as_bytes())?;
    Ok(w.add_channel(id, topic.channel(), "cdr", &BTreeMap::new())?)
}

impl McapRecorder {
    /// Create the file and declare every channel with its schema.
    pub fn create(path: &Path, p: &LoggerParams, epoch: EpochMap) -> Result<Self, RecorderError> {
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
        channels[Topic::Sensor as usize] = schema_and_channel(
            &mut w,
            "flexjoint_msgs/msg/JointSensorSample",
            &ros2msg_schema::<JointSensorSample>(),
            Topic::Sensor,
        )?;
        channels[Topic::Command as usize] = schema_and_channel(
            &mut w,
            "flexjoint_msgs/msg/MotorCommand",
            &ros2msg_schema::<MotorCommand>(),
            Topic::Command,
        )?;
        channels[Topic::ControllerState as usize] = schema_and_channel(
            &mut w,
            "flexjoint_msgs/msg/ControllerState",
            &ros2msg_schema::<ControllerState>(),
            Topic::ControllerState,
        )?;
        channels[Topic::PlantTruth as usize] = schema_and_channel(
            &mut w,
            "flexjoint_msgs/msg/PlantTruth",
            &ros2msg_schema::<PlantTruth>(),
            Topic::PlantTruth,
        )?;
        channels[Topic::Timing as usize] = schema_and_channel(
            &mut w,
            "flexjoint_msgs/msg/TimingSummary",
            &ros2msg_schema::<TimingSummary>(),
            Topic::Timing,
        )?;
        let log_schema = w.add_schema("foxglove.Log", "jsonschema", FOXGLOVE_LOG_JSON_SCHEMA.as_bytes())?;
        channels[Topic::Log as usize] = w.add_channel(log_schema, Topic::Log.channel(), "json", &BTreeMap::new())?;
        Ok(Self {
            writer: w,
            epoch,
            channels,
            stats: [TopicStats::default(); TOPICS],
            buf: Vec::with_capacity(256),
            write_ns: 0,
            writes: 0,
        })
    }

    /// Write one sample: `seq` and `stamp_ns` (CLOCK_MONOTONIC) from the sample, `recv_ns`
    /// (CLOCK_MONOTONIC) when the logger got it, `publisher` its iceoryx2 publisher id (gaps are
    /// counted per publisher).
    #[allow(clippy::too_many_arguments)]
    pub fn record<T: Serialize>(
        &mut self,
        topic: Topic,
        publisher: u128,
        seq: u64,
        stamp_ns: u64,
        recv_ns: u64,
        sample: &T,
    ) -> Result<(), RecorderError> {
        let t = Instant::now();
        encode_cdr(sample, &mut self.buf)?;
        let header = MessageHeader {
            channel_id: self.channels[topic as usize],
            sequence: seq as u32,
            log_time: self.epoch.to_unix_ns(recv_ns),
            publish_time: self.epoch.to_unix_ns(stamp_ns),
        };
        self.writer.write_to_known_channel(&header, &self.buf)?;
        self.write_ns += t.elapsed().as_nanos() as u64;
        self.writes += 1;
        self.stats[topic as usize].saw(seq, Some(publisher));
        Ok(())
    }

    /// Write one text event to `/log` (`foxglove.Log`).
    pub fn log(
        &mut self,
        stamp_ns: u64,
        recv_ns: u64,
        level: u64,
        source: &str,
        text: &str,
    ) -> Result<(), RecorderError> {
        let unix = self.epoch.to_unix_ns(stamp_ns);
        let json = foxglove_log_json(unix, level, source, text);
        let stats = &mut self.stats[Topic::Log as usize];
        let seq = stats.messages;
        let header = MessageHeader {
            channel_id: self.channels[Topic::Log as usize],
            sequence: seq as u32,
            log_time: self.epoch.to_unix_ns(recv_ns),
            publish_time: unix,
        };
        self.writer.write_to_known_channel(&header, json.as_bytes())?;
        stats.saw(seq, None);
        Ok(())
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
        self.epoch.to_unix_ns(mono_ns)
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
        let t = self.epoch.to_unix_ns(end_mono_ns);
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
