//! The official `foxglove.Log` message (Foxglove's Log panel) for the `/log` channel of the MCAP
//! file and of the live view: schema and encoding taken from the `foxglove` SDK, not pasted.
//!
//! Why from the SDK: the schema is a protobuf `FileDescriptorSet` the SDK generates from
//! Foxglove's own `.proto` files, so the `/log` channel carries exactly the schema Foxglove
//! publishes (name `foxglove.Log`, encoding `protobuf`), file and line included.

use foxglove::Encode;

/// A `/log` line the SDK could not encode.
#[derive(Debug, thiserror::Error)]
#[error("cannot encode a foxglove.Log message: {0}")]
pub struct LogEncodeError(pub String);
use foxglove::messages::{Log, Timestamp};

/// Schema name, encoding and data of `foxglove.Log`, as the SDK declares it.
#[derive(Debug, Clone)]
pub struct LogSchema {
    /// `foxglove.Log`.
    pub name: String,
    /// `protobuf`.
    pub encoding: String,
    /// The binary `FileDescriptorSet`.
    pub data: Vec<u8>,
}

/// The schema of the `/log` channel.
pub fn log_schema() -> LogSchema {
    let s = Log::get_schema().expect("the foxglove SDK declares a schema for foxglove.Log");
    LogSchema { name: s.name, encoding: s.encoding, data: s.data.into_owned() }
}

/// The message encoding of the `/log` channel (`protobuf`).
pub fn log_message_encoding() -> String {
    Log::get_message_encoding()
}

/// One log line as a `foxglove.Log` message.
#[derive(Debug, Clone, Copy)]
pub struct LogLine<'a> {
    /// When it was emitted [Unix ns].
    pub unix_ns: u64,
    /// `foxglove.Log` level: 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL (others: 0 UNKNOWN).
    pub level: u64,
    /// The emitting process.
    pub name: &'a str,
    /// The text.
    pub message: &'a str,
    /// Source file that emitted it.
    pub file: &'a str,
    /// Line in that file.
    pub line: u64,
}

/// Encode `line` into `buf` (cleared first; reuse it to avoid allocating per message).
pub fn encode_log(line: &LogLine<'_>, buf: &mut Vec<u8>) -> Result<(), LogEncodeError> {
    buf.clear();
    let msg = Log {
        timestamp: Some(Timestamp::new(
            u32::try_from(line.unix_ns / 1_000_000_000).unwrap_or(u32::MAX),
            (line.unix_ns % 1_000_000_000) as u32,
        )),
        level: if line.level <= 5 { line.level as i32 } else { 0 },
        message: line.message.to_owned(),
        name: line.name.to_owned(),
        file: line.file.to_owned(),
        line: u32::try_from(line.line).unwrap_or(u32::MAX),
    };
    msg.encode(buf).map_err(|e| LogEncodeError(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::Decode;

    #[test]
    fn the_schema_is_the_sdks_protobuf_foxglove_log() {
        let s = log_schema();
        assert_eq!((s.name.as_str(), s.encoding.as_str()), ("foxglove.Log", "protobuf"));
        assert_eq!(log_message_encoding(), "protobuf");
        // A FileDescriptorSet that names the message and its fields.
        let text = String::from_utf8_lossy(&s.data);
        for word in ["foxglove/Log.proto", "Log", "timestamp", "level", "message", "name", "file", "line"] {
            assert!(text.contains(word), "{word} missing from the descriptor");
        }
    }

    #[test]
    fn a_line_round_trips_with_file_and_line() {
        let mut buf = Vec::new();
        let line = LogLine {
            unix_ns: 1_765_000_000_123_456_789,
            level: 3,
            name: "controller",
            message: "overrun",
            file: "controller/src/process.rs",
            line: 42,
        };
        encode_log(&line, &mut buf).unwrap();
        let back = Log::decode(&buf[..]).unwrap();
        let t = back.timestamp.unwrap();
        assert_eq!((t.sec(), t.nsec()), (1_765_000_000, 123_456_789));
        assert_eq!((back.level, back.name.as_str(), back.message.as_str()), (3, "controller", "overrun"));
        assert_eq!((back.file.as_str(), back.line), ("controller/src/process.rs", 42));
        encode_log(&LogLine { level: 99, ..line }, &mut buf).unwrap();
        assert_eq!(Log::decode(&buf[..]).unwrap().level, 0, "an unknown level is UNKNOWN");
    }
}
