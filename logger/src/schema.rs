//! How each topic is written: a ROS 2 `.msg` schema and CDR (little endian) messages, which
//! Foxglove, PlotJuggler and the `mcap` Python/TypeScript readers decode without code of ours.
//!
//! Why generated: the sample structs in `common::samples` are the one definition of every layout.
//! The `.msg` text is derived from the struct itself (its serde field order and field types), and
//! the CDR body is produced by `cdr-encoding` (the serde CDR implementation of RustDDS) from the
//! same struct, so schema and bytes cannot drift apart. Every field is 8 bytes wide (u64/f64), so
//! the CDR body has no padding: 4 bytes of encapsulation header + 8 bytes per field.

use serde::Serialize;

/// CDR encapsulation header: representation CDR_LE (0x0001), options 0. Part of the CDR standard
/// (OMG DDS-XTypes 7.6.3.1.2), written before every message body.
const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A `.msg` schema for a flat struct of u64/f64 fields, from its serde serialisation of the
/// default value (serde_json writes fields in declaration order, `0` for integers and `0.0` for
/// floats).
pub fn ros2msg_schema<T: Serialize + Default>() -> String {
    let json = serde_json::to_string(&T::default()).expect("flat sample structs serialise to JSON");
    let body = json.trim_start_matches('{').trim_end_matches('}');
    let mut out = String::new();
    for field in body.split(',') {
        let (name, value) = field.split_once(':').expect("\"name\":value");
        let name = name.trim_matches('"');
        let ty = if value.contains('.') { "float64" } else { "uint64" };
        out.push_str(ty);
        out.push(' ');
        out.push_str(name);
        out.push('\n');
    }
    out
}

/// Encode one sample as CDR into `buf` (cleared first; reuse it to avoid allocating per message).
pub fn encode_cdr<T: Serialize>(value: &T, buf: &mut Vec<u8>) -> Result<(), cdr_encoding::Error> {
    buf.clear();
    buf.extend_from_slice(&CDR_LE_HEADER);
    cdr_encoding::to_writer::<T, byteorder::LittleEndian, _>(&mut *buf, value)
}

/// The JSON Schema of `foxglove.Log` (Foxglove's Log panel), for the `/log` channel.
pub const FOXGLOVE_LOG_JSON_SCHEMA: &str = r#"{"title":"foxglove.Log","description":"A log message","type":"object","properties":{"timestamp":{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}},"level":{"title":"foxglove.LogLevel","type":"integer","oneOf":[{"title":"UNKNOWN","const":0},{"title":"DEBUG","const":1},{"title":"INFO","const":2},{"title":"WARNING","const":3},{"title":"ERROR","const":4},{"title":"FATAL","const":5}]},"message":{"type":"string"},"name":{"type":"string"},"file":{"type":"string"},"line":{"type":"integer","minimum":0}}}"#;

/// One `foxglove.Log` message as JSON.
pub fn foxglove_log_json(unix_ns: u64, level: u64, name: &str, message: &str) -> String {
    serde_json::json!({
        "timestamp": { "sec": unix_ns / 1_000_000_000, "nsec": unix_ns % 1_000_000_000 },
        "level": level,
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    })
    .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::samples::{ControllerState, JointSensorSample, MotorCommand, PlantTruth, TimingSummary};

    #[test]
    fn schema_follows_the_struct() {
        let s = ros2msg_schema::<JointSensorSample>();
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines.len(), 9);
        assert_eq!(lines[0], "uint64 seq");
        assert_eq!(lines[1], "uint64 stamp_ns");
        assert_eq!(lines[3], "float64 tau_nm");
        assert_eq!(lines[8], "uint64 status");
    }

    fn roundtrip<T: Serialize + Default + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug>(v: T) {
        let mut buf = Vec::new();
        encode_cdr(&v, &mut buf).unwrap();
        let fields = ros2msg_schema::<T>().lines().count();
        assert_eq!(buf.len(), 4 + 8 * fields, "no padding: header + 8 bytes per field");
        assert_eq!(&buf[..4], &CDR_LE_HEADER);
        let (back, _) = cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(&buf[4..]).unwrap();
        assert_eq!(back, v);
    }

    #[test]
    fn cdr_round_trips_every_topic() {
        roundtrip(JointSensorSample { seq: 3, stamp_ns: 7, tau_nm: -1.25, status: 2, ..Default::default() });
        roundtrip(MotorCommand { seq: 1, tau_m_nm: 0.5, ..Default::default() });
        roundtrip(ControllerState { d_hat_nm: 3.0, exec_ns: 1234, ..Default::default() });
        roundtrip(PlantTruth { q_rad: 0.1, cmd_seq: u64::MAX, ..Default::default() });
        roundtrip(TimingSummary { wake_max_ns: 99, rms_e_nm: 0.5, ..Default::default() });
    }

    #[test]
    fn cdr_field_layout_is_little_endian_in_declaration_order() {
        let mut buf = Vec::new();
        encode_cdr(&MotorCommand { seq: 0x0102, tau_m_nm: 1.5, ..Default::default() }, &mut buf).unwrap();
        assert_eq!(&buf[4..12], &0x0102u64.to_le_bytes());
        assert_eq!(&buf[28..36], &1.5f64.to_le_bytes()); // 4th field
    }

    #[test]
    fn log_json_has_the_foxglove_fields() {
        let v: serde_json::Value =
            serde_json::from_str(&foxglove_log_json(1_765_000_000_123_456_789, 3, "controller", "hi")).unwrap();
        assert_eq!(v["timestamp"]["sec"], 1_765_000_000u64);
        assert_eq!(v["timestamp"]["nsec"], 123_456_789u64);
        assert_eq!(v["level"], 3);
        assert_eq!(v["name"], "controller");
    }
}
