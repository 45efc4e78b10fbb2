//! One declaration per logged message: the shared-memory layout, its ROS 2 `.msg` schema (field
//! types, units and docs as comments, flag constants), its CDR form and what a recorder needs to
//! stamp it.
//!
//! Why a macro: the struct that crosses iceoryx2 and the schema text that Foxglove and the MCAP
//! readers decode its CDR bytes with must never drift apart. [`wire_message!`] declares the
//! struct and, from the same tokens, its [`Message`] description and its serde form; each field's
//! ROS type comes from its Rust type through [`WireField`], so a field of a type that has no ROS
//! equivalent does not compile, and an `i64` or `bool` field is declared as `int64`/`bool`, never
//! guessed. [`flag_bits!`] declares a module of bit constants together with their descriptions,
//! which the schema lists as constants (`uint64 SATURATED=2`), so Raw Messages and plots can name
//! them.
//!
//! **Per-joint fields.** In shared memory every per-joint field is a fixed array of
//! [`MAX_JOINTS`](crate::samples::MAX_JOINTS) entries (a loan is one fixed-size block, the cycle
//! allocation-free, a C or Python driver a plain struct); the message says how many are in use
//! (`joints = joint_count`). The record holds only those: the schema declares such a field as a
//! sequence (`float64[] tau_nm`), and the serde form writes the first `joint_count` entries (CDR:
//! a length, then the values). A one-joint run's file is as small as before the arm existed, and
//! Foxglove plots `/joint/sensor.tau_nm[0]`.
//!
//! The schema text ([`ros2msg_schema`]) starts every message with a `std_msgs/Header` (the sample's
//! own time on the Unix epoch: Foxglove's "header stamp"), and embeds the definitions it depends
//! on, as the `ros2msg` encoding of MCAP requires.

use std::fmt::Write as _;

/// A Rust type a wire message may hold: a primitive (a ROS 2 scalar) or a fixed array of one (a
/// per-joint field: in the record, a sequence of the message's joint count).
pub trait WireField: Copy {
    /// Its ROS 2 `.msg` element type name.
    const ROS_TYPE: &'static str;
    /// True for a per-joint array (`float64[]` in the schema).
    const PER_JOINT: bool = false;
    /// Elements in shared memory: 1 for a scalar, N for an array `[T; N]`.
    const COUNT: usize = 1;
    /// What the record holds, as serde decodes it.
    type Decoded: for<'de> serde::Deserialize<'de>;
    /// Write the field as the record holds it: a scalar as it is, an array's first `joints`
    /// entries as a sequence.
    fn serialize_wire<S: serde::Serializer>(&self, joints: usize, s: S) -> Result<S::Ok, S::Error>;
    /// The field from what the record holds (an array longer than the capacity is refused).
    fn from_decoded(d: Self::Decoded) -> Result<Self, String>;
}

impl<T: WireField + Default + serde::Serialize + for<'de> serde::Deserialize<'de>, const N: usize> WireField for [T; N]
where
    [T; N]: Default,
{
    const ROS_TYPE: &'static str = T::ROS_TYPE;
    const PER_JOINT: bool = true;
    const COUNT: usize = N;
    type Decoded = Vec<T>;
    fn serialize_wire<S: serde::Serializer>(&self, joints: usize, s: S) -> Result<S::Ok, S::Error> {
        serde::Serialize::serialize(&self[..joints.min(N)], s)
    }
    fn from_decoded(d: Vec<T>) -> Result<Self, String> {
        if d.len() > N {
            return Err(format!("{} entries, more than the {N} a sample holds", d.len()));
        }
        let mut a = <[T; N]>::default();
        a[..d.len()].copy_from_slice(&d);
        Ok(a)
    }
}

macro_rules! wire_primitive {
    ($($t:ty => $name:literal),* $(,)?) => { $(
        impl WireField for $t {
            const ROS_TYPE: &'static str = $name;
            type Decoded = $t;
            fn serialize_wire<S: serde::Serializer>(&self, _joints: usize, s: S) -> Result<S::Ok, S::Error> {
                serde::Serialize::serialize(self, s)
            }
            fn from_decoded(d: $t) -> Result<Self, String> {
                Ok(d)
            }
        }
    )* };
}
wire_primitive!(u64 => "uint64", i64 => "int64", u32 => "uint32", i32 => "int32", u8 => "uint8", f64 => "float64", f32 => "float32", bool => "bool");

/// A field with the joint count of its message, for [`WireField::serialize_wire`] (used by the
/// serde impls [`wire_message!`] writes).
#[derive(Debug)]
pub struct Wire<'a, T>(pub &'a T, pub usize);

impl<T: WireField> serde::Serialize for Wire<'_, T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.0.serialize_wire(self.1, s)
    }
}

/// One field of a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldDef {
    /// Field name (snake_case, as in the struct).
    pub name: &'static str,
    /// ROS 2 type (the element type of a per-joint field).
    pub ros_type: &'static str,
    /// A per-joint field: a sequence of the message's joint count in the record (`float64[]`).
    pub per_joint: bool,
    /// The field's doc comment, line by line (units in brackets).
    pub doc: &'static [&'static str],
    /// Byte offset in the shared-memory struct (`#[repr(C)]`).
    pub offset: usize,
    /// Bytes in the shared-memory struct (all elements of an array).
    pub size: usize,
    /// Elements: 1 for a scalar, the array length of a per-joint field.
    pub count: usize,
}

/// One named constant (a flag bit or an enumeration value) of a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConstDef {
    /// Name (UPPER_SNAKE_CASE).
    pub name: &'static str,
    /// Value.
    pub value: u64,
    /// Its doc comment, line by line.
    pub doc: &'static [&'static str],
}

/// What the logger needs to know of a message type.
pub trait Message: serde::Serialize {
    /// Its ROS 2 name, e.g. `flexjoint_msgs/msg/JointSensorSample`.
    const ROS_NAME: &'static str;
    /// Its iceoryx2 type name (`flexjoint::JointSensorSample_v2`): a subscriber or publisher of
    /// another type name, size or alignment gets `IncompatibleTypes` from iceoryx2.
    const TYPE_NAME: &'static str;
    /// Bytes of the shared-memory struct.
    const SIZE: usize;
    /// Its alignment [bytes].
    const ALIGN: usize;
    /// The message's doc comment.
    const DOC: &'static [&'static str];
    /// Fields in declaration (= CDR) order.
    const FIELDS: &'static [FieldDef];
    /// Named constants of its flag and mode fields.
    const CONSTANTS: &'static [&'static [ConstDef]];
    /// Its sequence number.
    fn seq(&self) -> u64;
    /// CLOCK_MONOTONIC time of the sample [ns] (the header stamp in real time).
    fn stamp_ns(&self) -> u64;
    /// The plant tick (sample index) it belongs to: its header stamp in lockstep is the run's start
    /// plus this many periods. None for messages not tied to a tick.
    fn tick(&self) -> Option<u64>;
    /// Joints whose entries of the per-joint fields are in use (0 for a message without them).
    fn joints(&self) -> usize;
}

/// One channel as the MCAP file declares it, and the live view serves it: topic, schema, encodings.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ChannelSpec {
    /// Topic, e.g. `/controller/state`.
    pub topic: String,
    /// Schema name, e.g. `flexjoint_msgs/msg/ControllerState`.
    pub schema_name: String,
    /// Schema encoding (`ros2msg`, `protobuf`).
    pub schema_encoding: String,
    /// Schema data (the `.msg` text, a descriptor set).
    pub schema_data: Vec<u8>,
    /// Message encoding (`cdr`, `protobuf`).
    pub message_encoding: String,
}

/// Declare a module of `u64` bit constants and their descriptions ([`ConstDef`]s in `DEFS`).
#[macro_export]
macro_rules! flag_bits {
    (
        $(#[doc = $doc:literal])*
        pub mod $module:ident {
            $( $(#[doc = $cdoc:literal])* $name:ident = $value:expr; )*
        }
    ) => {
        $(#[doc = $doc])*
        pub mod $module {
            $( $(#[doc = $cdoc])* pub const $name: u64 = $value; )*
            /// Every constant above with its description (for the `.msg` schema).
            pub const DEFS: &[$crate::msg::ConstDef] =
                &[ $( $crate::msg::ConstDef { name: stringify!($name), value: $value, doc: &[$($cdoc),*] } ),* ];

            /// A set of these bits, typed; the wire field stays the bare `u64` the schema declares.
            #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
            pub struct Bits(pub u64);

            impl Bits {
                /// True if every bit of `mask` is set.
                pub const fn has(self, mask: u64) -> bool {
                    self.0 & mask == mask
                }
                /// The names of the single bits that are set, in declaration order (for messages).
                pub fn names(self) -> impl Iterator<Item = &'static str> {
                    DEFS.iter().filter(move |d| d.value.count_ones() == 1 && self.0 & d.value != 0).map(|d| d.name)
                }
            }
        }
    };
}

/// Declare a logged sample: the `#[repr(C)]` zero-copy struct with its iceoryx2 type name, its
/// [`Message`] description and its serde form (per-joint fields: the first `joints` entries), from
/// one list of fields.
///
/// `tick = field` names the field holding the plant tick (`seq` of the sensor sample); `tick = none`
/// for messages not tied to one. `joints = field` names the joint count of the per-joint fields
/// (`joints = none`: a message without them). `constants = [module, ...]` names [`flag_bits!`]
/// modules in scope. With the `iceoryx2` feature, iceoryx2's `ZeroCopySend` is derived (with
/// `type_name`) and must be in scope (its derive refers to the trait unqualified).
#[macro_export]
macro_rules! wire_message {
    (
        $(#[doc = $doc:literal])*
        #[type_name($type_name:literal)]
        #[ros(name = $ros:literal, stamp = $stamp:ident, tick = $tick:ident, joints = $joints:ident, constants = [$($consts:ident),* $(,)?])]
        pub struct $name:ident {
            $( $(#[doc = $fdoc:literal])* pub $field:ident : $ty:ty ),* $(,)?
        }
    ) => {
        $(#[doc = $doc])*
        #[derive(Debug, Clone, Copy, Default, PartialEq)]
        #[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend), type_name($type_name))]
        #[repr(C)]
        pub struct $name {
            $( $(#[doc = $fdoc])* pub $field: $ty ),*
        }

        impl $crate::msg::Message for $name {
            const ROS_NAME: &'static str = $ros;
            const TYPE_NAME: &'static str = $type_name;
            const SIZE: usize = ::core::mem::size_of::<$name>();
            const ALIGN: usize = ::core::mem::align_of::<$name>();
            const DOC: &'static [&'static str] = &[$($doc),*];
            const FIELDS: &'static [$crate::msg::FieldDef] = &[
                $( $crate::msg::FieldDef {
                    name: stringify!($field),
                    ros_type: <$ty as $crate::msg::WireField>::ROS_TYPE,
                    per_joint: <$ty as $crate::msg::WireField>::PER_JOINT,
                    doc: &[$($fdoc),*],
                    offset: ::core::mem::offset_of!($name, $field),
                    size: ::core::mem::size_of::<$ty>(),
                    count: <$ty as $crate::msg::WireField>::COUNT,
                } ),*
            ];
            const CONSTANTS: &'static [&'static [$crate::msg::ConstDef]] = &[$($consts::DEFS),*];
            fn seq(&self) -> u64 {
                self.seq
            }
            fn stamp_ns(&self) -> u64 {
                self.$stamp
            }
            fn tick(&self) -> Option<u64> {
                $crate::wire_message!(@tick self, $tick)
            }
            fn joints(&self) -> usize {
                $crate::wire_message!(@joints self, $joints)
            }
        }

        impl serde::Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                use serde::ser::SerializeStruct as _;
                let joints = <Self as $crate::msg::Message>::joints(self);
                let mut st = s.serialize_struct(stringify!($name), [$(stringify!($field)),*].len())?;
                $( st.serialize_field(stringify!($field), &$crate::msg::Wire(&self.$field, joints))?; )*
                st.end()
            }
        }

        impl<'de> serde::Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                #[derive(serde::Deserialize)]
                struct Decoded {
                    $( $field: <$ty as $crate::msg::WireField>::Decoded ),*
                }
                let w = <Decoded as serde::Deserialize>::deserialize(d)?;
                Ok(Self {
                    $( $field: <$ty as $crate::msg::WireField>::from_decoded(w.$field)
                        .map_err(|e| <D::Error as serde::de::Error>::custom(format!("{}: {e}", stringify!($field))))? ),*
                })
            }
        }
    };
    (@tick $self:ident, none) => { None };
    (@tick $self:ident, $field:ident) => { Some($self.$field) };
    (@joints $self:ident, none) => { 0 };
    (@joints $self:ident, $field:ident) => { ($self.$field as usize) };
}

/// The `std_msgs/Header` every message starts with, and its dependency, as embedded definitions.
const HEADER_DEPENDENCIES: &str = "\
================================================================================
MSG: std_msgs/Header
# Standard metadata for higher-level stamped data types.
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
";

fn comment(doc: &[&str]) -> String {
    doc.iter().map(|l| l.trim()).filter(|l| !l.is_empty()).collect::<Vec<_>>().join(" ")
}

/// The `.msg` schema of `M` for the MCAP `ros2msg` encoding: a leading `std_msgs/Header header`,
/// every field with its doc as a comment, the named constants, and the embedded definitions of
/// `std_msgs/Header` and `builtin_interfaces/Time`.
pub fn ros2msg_schema<M: Message>() -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# {}: {}", M::ROS_NAME, comment(M::DOC));
    let _ = writeln!(
        s,
        "std_msgs/Header header  # stamp: the sample's own time on the Unix epoch of the run (lockstep: start + simulated time)"
    );
    for f in M::FIELDS {
        let ty = if f.per_joint { format!("{}[]", f.ros_type) } else { f.ros_type.to_owned() };
        let _ = writeln!(s, "{ty} {}  # {}", f.name, comment(f.doc));
    }
    for c in M::CONSTANTS.iter().flat_map(|defs| defs.iter()) {
        let _ = writeln!(s, "uint64 {}={}  # {}", c.name, c.value, comment(c.doc));
    }
    s.push_str(HEADER_DEPENDENCIES);
    s
}

/// The CDR form of `std_msgs/Header` (stamp split into seconds and nanoseconds, empty frame id).
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Header {
    /// Seconds of the Unix time.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
    /// Coordinate frame: none.
    pub frame_id: &'static str,
}

impl Header {
    /// The header of a sample at Unix time `unix_ns`.
    pub fn at(unix_ns: u64) -> Self {
        Self { sec: (unix_ns / 1_000_000_000) as i32, nanosec: (unix_ns % 1_000_000_000) as u32, frame_id: "" }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[cfg(feature = "iceoryx2")]
    use iceoryx2::prelude::ZeroCopySend; // the derive names it unqualified

    crate::flag_bits! {
        /// Test bits.
        pub mod test_bits {
            /// The first.
            A = 1 << 0;
            /// The second
            /// (two lines).
            B = 1 << 3;
        }
    }

    #[test]
    fn typed_bits_test_membership_and_name_the_set_bits() {
        let b = test_bits::Bits(test_bits::A | test_bits::B);
        assert!(b.has(test_bits::A) && b.has(test_bits::B) && b.has(test_bits::A | test_bits::B));
        assert!(!test_bits::Bits(test_bits::A).has(test_bits::A | test_bits::B));
        assert_eq!(b.names().collect::<Vec<_>>(), ["A", "B"]);
        assert_eq!(test_bits::Bits(0).names().count(), 0);
    }

    crate::wire_message! {
        /// A test message.
        #[type_name("flexjoint::TestMessage_v1")]
        #[ros(name = "flexjoint_msgs/msg/Test", stamp = stamp_ns, tick = none, joints = count, constants = [test_bits])]
        pub struct TestMessage {
            /// Sequence.
            pub seq: u64,
            /// Joints in use.
            pub count: u64,
            /// Time [ns].
            pub stamp_ns: u64,
            /// A signed count.
            pub delta: i64,
            /// A switch.
            pub on: bool,
            /// A value [Nm].
            pub tau_nm: f64,
            /// Per joint [Nm].
            pub joints_nm: [f64; 3],
        }
    }

    #[test]
    fn types_come_from_the_rust_types_and_constants_are_listed() {
        let s = ros2msg_schema::<TestMessage>();
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines[0], "# flexjoint_msgs/msg/Test: A test message.");
        assert!(lines[1].starts_with("std_msgs/Header header  # "));
        assert_eq!(lines[2], "uint64 seq  # Sequence.");
        assert_eq!(lines[5], "int64 delta  # A signed count.");
        assert_eq!(lines[6], "bool on  # A switch.");
        assert_eq!(lines[7], "float64 tau_nm  # A value [Nm].");
        assert_eq!(lines[8], "float64[] joints_nm  # Per joint [Nm].");
        assert_eq!(lines[9], "uint64 A=1  # The first.");
        assert_eq!(lines[10], "uint64 B=8  # The second (two lines).");
        assert!(s.contains("MSG: std_msgs/Header\n") && s.contains("MSG: builtin_interfaces/Time\n"), "{s}");
        assert_eq!((test_bits::A, test_bits::B), (1, 8));
        let m = TestMessage { seq: 4, stamp_ns: 9, count: 2, ..Default::default() };
        assert_eq!((m.seq(), m.stamp_ns(), m.tick(), m.joints()), (4, 9, None, 2));
    }

    /// The record holds the joints in use only: CDR writes a length and that many values, and
    /// reads them back into the fixed array (the rest zero); a count beyond the capacity is capped.
    #[test]
    fn per_joint_fields_are_sequences_of_the_joint_count() {
        let m = TestMessage { seq: 1, count: 2, joints_nm: [1.5, -2.0, 7.0], ..Default::default() };
        let mut buf = Vec::new();
        cdr_encoding::to_writer::<_, byteorder::LittleEndian, _>(&mut buf, &m).unwrap();
        // seq, count, stamp_ns, delta (8 bytes each), on (1 byte, 7 of padding), tau_nm; then the
        // sequence: its u32 length, 4 bytes of padding, the two f64.
        let (back, _) = cdr_encoding::from_bytes::<TestMessage, byteorder::LittleEndian>(&buf).unwrap();
        assert_eq!(back, TestMessage { joints_nm: [1.5, -2.0, 0.0], ..m });
        let tail = &buf[buf.len() - 24..];
        assert_eq!(&tail[..4], &2u32.to_le_bytes(), "sequence length = joint count");
        assert_eq!(&tail[8..16], &1.5f64.to_le_bytes());
        let wide = TestMessage { count: 99, ..m };
        let mut buf = Vec::new();
        cdr_encoding::to_writer::<_, byteorder::LittleEndian, _>(&mut buf, &wide).unwrap();
        let (back, _) = cdr_encoding::from_bytes::<TestMessage, byteorder::LittleEndian>(&buf).unwrap();
        assert_eq!(back.joints_nm, [1.5, -2.0, 7.0], "capped at the capacity");
    }

    #[test]
    fn header_splits_unix_time() {
        let h = Header::at(1_765_000_000_123_456_789);
        assert_eq!((h.sec, h.nanosec), (1_765_000_000, 123_456_789));
    }
}
