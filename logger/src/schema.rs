//! How each topic is written: a ROS 2 `.msg` schema and CDR (little endian) messages, which
//! Foxglove, PlotJuggler and the `mcap` Python/TypeScript readers decode without code of ours.
//!
//! Why nothing is written by hand here: each sample struct is declared once with
//! `flexjoint_common::wire_message!`, which also describes it ([`Message`]): the `.msg` text comes
//! from that description ([`ros2msg_schema`]: a `std_msgs/Header`, then the fields with their ROS
//! types taken from the Rust types, docs and units as comments, the flag constants, the embedded
//! definitions), and the CDR body is produced by `cdr-encoding` (the serde CDR implementation of
//! RustDDS) from the same struct, behind the same header, so schema and bytes cannot drift apart.

pub use flexjoint_common::msg::{Header, Message, ros2msg_schema};
use serde::Serialize;

/// CDR encapsulation header: representation CDR_LE (0x0001), options 0. Part of the CDR standard
/// (OMG DDS-XTypes 7.6.3.1.2), written before every message body.
const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Encode one sample behind its `std_msgs/Header` as CDR into `buf` (cleared first; reuse it to
/// avoid allocating per message).
pub fn encode_cdr<T: Serialize>(header: &Header, value: &T, buf: &mut Vec<u8>) -> Result<(), cdr_encoding::Error> {
    buf.clear();
    buf.extend_from_slice(&CDR_LE_HEADER);
    cdr_encoding::to_writer::<_, byteorder::LittleEndian, _>(&mut *buf, &(header, value))
}

/// The header as decoded (the frame id owned).
#[derive(serde::Deserialize)]
struct DecodedHeader {
    sec: i32,
    nanosec: u32,
    #[allow(dead_code)]
    frame_id: String,
}

/// Decode what [`encode_cdr`] wrote: the header's stamp [Unix ns] and the sample.
pub fn decode_cdr<T: serde::de::DeserializeOwned>(data: &[u8]) -> Result<(u64, T), String> {
    if data.len() < 4 || data[..4] != CDR_LE_HEADER {
        return Err("not CDR little endian".to_owned());
    }
    let ((h, v), _) = cdr_encoding::from_bytes::<(DecodedHeader, T), byteorder::LittleEndian>(&data[4..])
        .map_err(|e| e.to_string())?;
    let stamp = u64::try_from(h.sec).map_err(|_| format!("header stamp {} s before 1970", h.sec))? * 1_000_000_000
        + u64::from(h.nanosec);
    Ok((stamp, v))
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::samples::{ControllerState, JointSensorSample, MotorCommand, PlantTruth, TimingSummary};

    #[test]
    fn schema_follows_the_struct_behind_a_header() {
        let s = ros2msg_schema::<JointSensorSample>();
        let lines: Vec<&str> = s.lines().filter(|l| !l.starts_with('#')).collect();
        assert!(lines[0].starts_with("std_msgs/Header header"));
        assert!(lines[1].starts_with("uint64 seq  # "));
        assert!(lines[2].starts_with("uint64 stamp_ns  # CLOCK_MONOTONIC"));
        assert!(lines[4].starts_with("uint64 joint_count  # "), "{}", lines[4]);
        assert!(lines[5].starts_with("uint64 status  # "));
        assert!(lines[6].starts_with("float64[] tau_nm  # "), "{}", lines[6]);
        assert!(lines[11].starts_with("uint64 WATCHDOG_SAFE_TORQUE=1  # "), "{}", lines[11]);
        assert!(s.contains("uint64 SHUTDOWN=8"));
        let cmd = ros2msg_schema::<MotorCommand>();
        assert!(cmd.contains("uint64 SATURATED=2") && cmd.contains("uint64 MODE_PD_DOB=1"), "{cmd}");
    }

    /// The body after the encapsulation: header (sec, nanosec, frame_id "" = length 1 + NUL),
    /// padding to 8, then the struct's fields: 8 bytes each, a per-joint field its length (4
    /// bytes, padded to 8) and its `joint_count` values.
    fn roundtrip<T: Message + Default + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug>(v: T) {
        let mut buf = Vec::new();
        let h = Header::at(1_765_000_000_000_000_123);
        encode_cdr(&h, &v, &mut buf).unwrap();
        assert_eq!(&buf[..4], &CDR_LE_HEADER);
        assert_eq!(&buf[4..8], &1_765_000_000i32.to_le_bytes());
        assert_eq!(&buf[8..12], &123u32.to_le_bytes());
        assert_eq!(&buf[12..16], &1u32.to_le_bytes(), "frame_id length, NUL included");
        assert_eq!(buf[16], 0);
        let per_joint = T::FIELDS.iter().filter(|f| f.per_joint).count();
        let fields = 8 * (T::FIELDS.len() - per_joint) + per_joint * (8 + 8 * v.joints());
        assert_eq!(buf.len(), 4 + 16 + fields, "header 13 bytes + 3 of padding + fields");
        let (back, _) = cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(&buf[4 + 16..]).unwrap();
        assert_eq!(back, v);
        let (stamp, again) = decode_cdr::<T>(&buf).unwrap();
        assert_eq!((stamp, again), (1_765_000_000_000_000_123, v));
    }

    #[test]
    fn cdr_round_trips_every_topic() {
        use flexjoint_common::samples::per_joint;
        let one = |v: f64| per_joint(&[v]);
        roundtrip(JointSensorSample {
            seq: 3,
            stamp_ns: 7,
            joint_count: 1,
            tau_nm: one(-1.25),
            status: 2,
            ..Default::default()
        });
        roundtrip(MotorCommand { seq: 1, joint_count: 1, tau_m_nm: one(0.5), ..Default::default() });
        roundtrip(ControllerState {
            joint_count: 7,
            d_hat_nm: per_joint(&[3.0; 7]),
            exec_ns: 1234,
            ..Default::default()
        });
        roundtrip(PlantTruth {
            joint_count: 2,
            q_rad: per_joint(&[0.1, -0.2]),
            cmd_seq: u64::MAX,
            ..Default::default()
        });
        roundtrip(TimingSummary { wake_max_ns: 99, rms_e_nm: 0.5, ..Default::default() });
    }
}
