//! What travels under the [`crate::keys`].
//!
//! A topic's payload is the message's bytes exactly as the MCAP file holds them (so a remote file
//! equals the local one, and any Zenoh subscriber decodes it with the schema in [`RunInfo`]); the
//! record fields travel beside it in the sample's attachment, a fixed little-endian layout
//! ([`SampleMeta`]) rather than text, since it goes with every one of ~5000 messages a second. The
//! run's description and its end are JSON: once per run, read by people too.

use flexjoint_common::msg::ChannelSpec;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Version of this wire format; a remote logger refuses a bridge that speaks another.
pub const WIRE_VERSION: u32 = 1;

/// The record fields of one message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleMeta {
    /// The sample's own `seq` (MCAP `sequence`; `/log`: the line's number).
    pub sequence: u64,
    /// Header stamp = MCAP `publish_time` [Unix ns], on the stack's time base.
    pub publish_time: u64,
    /// iceoryx2 publisher id, for gaps counted per publisher (`None` for `/log`).
    pub publisher: Option<u128>,
}

/// A malformed attachment or document.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    /// The attachment is not [`SampleMeta::LEN`] bytes.
    #[error("sample attachment of {0} bytes (expected {len})", len = SampleMeta::LEN)]
    Attachment(usize),
    /// A JSON document did not parse.
    #[error("malformed {what}: {source}")]
    Json {
        /// Which document.
        what: &'static str,
        /// Why.
        source: serde_json::Error,
    },
}

impl SampleMeta {
    /// Bytes: sequence (u64), publish_time (u64), has-publisher (u8), publisher (u128); LE.
    pub const LEN: usize = 33;

    /// The attachment bytes.
    pub fn to_bytes(&self) -> [u8; Self::LEN] {
        let mut b = [0u8; Self::LEN];
        b[0..8].copy_from_slice(&self.sequence.to_le_bytes());
        b[8..16].copy_from_slice(&self.publish_time.to_le_bytes());
        if let Some(p) = self.publisher {
            b[16] = 1;
            b[17..33].copy_from_slice(&p.to_le_bytes());
        }
        b
    }

    /// Parse an attachment.
    pub fn from_bytes(b: &[u8]) -> Result<Self, WireError> {
        let b: &[u8; Self::LEN] = b.try_into().map_err(|_| WireError::Attachment(b.len()))?;
        let u64_at = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"));
        Ok(Self {
            sequence: u64_at(0),
            publish_time: u64_at(8),
            publisher: (b[16] == 1).then(|| u128::from_le_bytes(b[17..33].try_into().expect("16 bytes"))),
        })
    }
}

/// One metadata record of the MCAP file: its name and its map.
pub type MetadataRecord = (String, BTreeMap<String, String>);

/// The run as the bridge describes it to a late joiner (`bridge/info`): enough to write a file
/// whose channels, schemas and metadata are the local file's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// [`WIRE_VERSION`].
    pub wire_version: u32,
    /// The bridge's flexjoint version.
    pub flexjoint_version: String,
    /// The instance.
    pub instance: String,
    /// The stack runs in lockstep (times are simulated: log time = header stamp).
    pub lockstep: bool,
    /// Every channel, as the file declares it (schemas included).
    pub channels: Vec<ChannelSpec>,
    /// The channels the bridge publishes (`zenoh.topics`).
    pub bridged: Vec<String>,
    /// The stack's effective config (TOML).
    pub config_toml: String,
    /// The metadata known at the start: `run_config`, `host` (the stack's machine), `time_base`.
    pub metadata: Vec<MetadataRecord>,
    /// An arm's URDF as the stack loaded it (`arm.urdf` names a file on the robot, not here): what
    /// a remote logger draws the arm's 3D view with. Absent for the paper's joint (and from a
    /// bridge older than it).
    #[serde(default)]
    pub urdf: Option<String>,
}

/// A file of the stack's run directory, attached to the MCAP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunAttachment {
    /// File name.
    pub name: String,
    /// Media type.
    pub media_type: String,
    /// Contents.
    pub data: Vec<u8>,
}

/// The end of the run (`bridge/end`, sent once after the stack's processes wrote their reports).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunEnd {
    /// Why the bridge ended.
    pub reason: String,
    /// The metadata known at the end: `rt_settings`.
    pub metadata: Vec<MetadataRecord>,
    /// The run directory's `.hgrm` histograms and JSON reports.
    pub attachments: Vec<RunAttachment>,
    /// Messages the bridge dropped for the network (its queue was full), per channel.
    pub dropped: BTreeMap<String, u64>,
}

/// A parameter change asked over Zenoh (`bridge/param`, the query's payload).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamChange {
    /// The config key, e.g. `controller.kp`.
    pub key: String,
    /// A number, or text for `controller.mode`.
    pub value: serde_json::Value,
}

/// The controller's answer to a [`ParamChange`] (the reply's payload).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamOutcome {
    /// `param_status`: 1 applied, 2 refused.
    pub status: u64,
    /// The cycle from which it applies.
    pub applied_cycle: u64,
    /// What the controller said.
    pub message: String,
}

/// Encode a document.
pub fn to_json<T: Serialize>(doc: &T) -> Vec<u8> {
    serde_json::to_vec(doc).expect("our documents serialise")
}

/// Decode a document.
pub fn from_json<T: serde::de::DeserializeOwned>(what: &'static str, bytes: &[u8]) -> Result<T, WireError> {
    serde_json::from_slice(bytes).map_err(|source| WireError::Json { what, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_meta_round_trips_and_refuses_other_lengths() {
        for m in [
            SampleMeta { sequence: 0, publish_time: 0, publisher: None },
            SampleMeta { sequence: u64::MAX, publish_time: 1_765_000_000_123_456_789, publisher: Some(u128::MAX - 7) },
        ] {
            assert_eq!(SampleMeta::from_bytes(&m.to_bytes()).unwrap(), m);
        }
        let b = SampleMeta { sequence: 0x0102, publish_time: 3, publisher: Some(5) }.to_bytes();
        assert_eq!(&b[..2], &[0x02, 0x01], "little endian");
        assert!(matches!(SampleMeta::from_bytes(&b[..32]), Err(WireError::Attachment(32))));
        assert!(SampleMeta::from_bytes(&[]).is_err());
    }
}
