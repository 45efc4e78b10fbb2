//! The what-if record of a replay (`flexjoint replay --set ...`): the run's own file, every
//! schema, channel, message, metadata record and attachment copied, plus what the replayed
//! controller sent, on channels of their own with the same schemas ([`REPLAY_COMMAND`],
//! [`REPLAY_STATE`]), each stamped as the recorded message of the same cycle — so Foxglove plots
//! `/replay/motor/command.tau_m_nm[0]` beside `/motor/command.tau_m_nm[0]` on one time axis, with
//! the run's layout, and `report` reads it as the run it is.

use crate::reader::{ReadError, RunFile};
use crate::recorder::Topic;
use crate::schema::{Header, decode_cdr, encode_cdr};
use flexjoint_common::samples::{ControllerState, MotorCommand};
use mcap::WriteOptions;
use mcap::records::{MessageHeader, Metadata};
use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::path::Path;

/// The replayed commands' channel.
pub const REPLAY_COMMAND: &str = "/replay/motor/command";
/// The replayed controller states' channel.
pub const REPLAY_STATE: &str = "/replay/controller/state";
/// The metadata record that says what was replayed (config, changes, outcome).
pub const REPLAY_METADATA: &str = "replay";

/// Why the what-if record could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReplayFileError {
    /// Reading the run failed.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// Writing the new file failed.
    #[error("cannot write {path}: {detail}")]
    Write {
        /// The file.
        path: String,
        /// Why.
        detail: String,
    },
}

/// Write `out`: the run of `src` with the `replayed` cycles (command, state) beside it, and the
/// `replay` metadata record. The source is read twice (stamps, then the copy).
pub fn write(
    src: &mut RunFile,
    out: &Path,
    replayed: &[(MotorCommand, ControllerState)],
    replay_metadata: BTreeMap<String, String>,
) -> Result<(), ReplayFileError> {
    let name = out.display().to_string();
    let werr = |e: &dyn std::fmt::Display| ReplayFileError::Write { path: name.clone(), detail: e.to_string() };
    // The recorded command of each cycle: its times and header stamp, for its replayed twin.
    let mut times: HashMap<u64, (u64, u64, u64)> = HashMap::new();
    src.for_each_message(|topic, h, data| {
        if topic == Topic::Command.channel()
            && let Ok((stamp, c)) = decode_cdr::<MotorCommand>(data)
        {
            times.insert(c.seq, (h.log_time, h.publish_time, stamp));
        }
        Ok(())
    })?;

    let file = std::fs::File::create(out).map_err(|e| werr(&e))?;
    let mut w = WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("")
        .library(concat!("flexjoint ", env!("CARGO_PKG_VERSION"), " replay (mcap 0.26)"))
        .create(BufWriter::with_capacity(1 << 20, file))
        .map_err(|e| werr(&e))?;
    // The source's channels, in id order, with their schemas.
    let mut ids: Vec<u16> = src.channels().keys().copied().collect();
    ids.sort_unstable();
    let mut map: HashMap<u16, u16> = HashMap::new();
    let mut schema_of_topic: HashMap<String, u16> = HashMap::new();
    for id in ids {
        let c = src.channels()[&id].clone();
        let schema = match &c.schema {
            Some(s) => w.add_schema(&s.name, &s.encoding, &s.data).map_err(|e| werr(&e))?,
            None => 0,
        };
        schema_of_topic.insert(c.topic.clone(), schema);
        let metadata: BTreeMap<String, String> = c.metadata.clone();
        map.insert(id, w.add_channel(schema, &c.topic, &c.message_encoding, &metadata).map_err(|e| werr(&e))?);
    }
    let replay_channel = |w: &mut mcap::Writer<BufWriter<std::fs::File>>, of: &str, topic: &str| {
        let schema = schema_of_topic.get(of).copied().ok_or_else(|| ReplayFileError::Write {
            path: name.clone(),
            detail: format!("the run has no {of} channel to take the schema from"),
        })?;
        w.add_channel(schema, topic, "cdr", &BTreeMap::new()).map_err(|e| werr(&e))
    };
    let command_channel = replay_channel(&mut w, Topic::Command.channel(), REPLAY_COMMAND)?;
    let state_channel = replay_channel(&mut w, Topic::ControllerState.channel(), REPLAY_STATE)?;

    let mut failed = None;
    src.for_each_message(|_topic, h, data| {
        let header = MessageHeader { channel_id: map[&h.channel_id], ..*h };
        if let Err(e) = w.write_to_known_channel(&header, data) {
            failed.get_or_insert(e.to_string());
        }
        Ok(())
    })?;
    if let Some(e) = failed {
        return Err(werr(&e));
    }
    let mut buf = Vec::new();
    for (i, (cmd, st)) in replayed.iter().enumerate() {
        let Some(&(log_time, publish_time, stamp)) = times.get(&cmd.seq) else { continue };
        let header = |channel_id| MessageHeader { channel_id, sequence: i as u32, log_time, publish_time };
        encode_cdr(&Header::at(stamp), cmd, &mut buf).map_err(|e| werr(&e))?;
        w.write_to_known_channel(&header(command_channel), &buf).map_err(|e| werr(&e))?;
        encode_cdr(&Header::at(stamp), st, &mut buf).map_err(|e| werr(&e))?;
        w.write_to_known_channel(&header(state_channel), &buf).map_err(|e| werr(&e))?;
    }
    for (rec_name, map) in src.metadata.iter() {
        w.write_metadata(&Metadata { name: rec_name.clone(), metadata: map.clone() }).map_err(|e| werr(&e))?;
    }
    w.write_metadata(&Metadata { name: REPLAY_METADATA.to_owned(), metadata: replay_metadata })
        .map_err(|e| werr(&e))?;
    for a in &src.attachments {
        w.attach(a).map_err(|e| werr(&e))?;
    }
    w.finish().map_err(|e| werr(&e))?;
    Ok(())
}
