//! One declaration per logged message: the shared-memory layout, its ROS 2 `.msg` schema (field
//! types, units and docs as comments, flag constants) and what a recorder needs to stamp it.
//!
//! Why a macro: the struct that crosses iceoryx2 and the schema text that Foxglove and the MCAP
//! readers decode its CDR bytes with must never drift apart. [`wire_message!`] declares the
//! struct and, from the same tokens, its [`Message`] description; each field's ROS type comes
//! from its Rust type through [`RosField`], so a field of a type that has no ROS equivalent does
//! not compile, and an `i64` or `bool` field is declared as `int64`/`bool`, never guessed.
//! [`flag_bits!`] declares a module of bit constants together with their descriptions, which the
//! schema lists as constants (`uint64 SATURATED=2`), so Raw Messages and plots can name them.
//!
//! The schema text ([`ros2msg_schema`]) starts every message with a `std_msgs/Header` (the sample's
//! own time on the Unix epoch: Foxglove's "header stamp"), and embeds the definitions it depends
//! on, as the `ros2msg` encoding of MCAP requires.

use std::fmt::Write as _;

/// A Rust type that has a ROS 2 equivalent: a primitive, or a fixed-size array of one.
pub trait RosField {
    /// Its ROS 2 `.msg` element type name.
    const ROS_TYPE: &'static str;
    /// `Some(N)` for a fixed-size array `T[N]` (CDR: N elements, no length prefix, as serde
    /// writes a Rust array); None for a scalar.
    const ARRAY_LEN: Option<usize> = None;
}

impl<T: RosField, const N: usize> RosField for [T; N] {
    const ROS_TYPE: &'static str = T::ROS_TYPE;
    const ARRAY_LEN: Option<usize> = Some(N);
}

macro_rules! ros_primitive {
    ($($t:ty => $name:literal),* $(,)?) => { $(impl RosField for $t { const ROS_TYPE: &'static str = $name; })* };
}
ros_primitive!(u64 => "uint64", i64 => "int64", u32 => "uint32", i32 => "int32", u8 => "uint8", f64 => "float64", f32 => "float32", bool => "bool");

/// One field of a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldDef {
    /// Field name (snake_case, as in the struct).
    pub name: &'static str,
    /// ROS 2 type (the element type of an array).
    pub ros_type: &'static str,
    /// `Some(N)` for a fixed-size array field (`float64[N]`).
    pub array_len: Option<usize>,
    /// The field's doc comment, line by line (units in brackets).
    pub doc: &'static [&'static str],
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

/// Declare a logged sample: the `#[repr(C)]` zero-copy struct with its iceoryx2 type name, and its
/// [`Message`] description, from one list of fields.
///
/// `tick = field` names the field holding the plant tick (`seq` of the sensor sample); `tick = none`
/// for messages not tied to one. `constants = [module, ...]` names [`flag_bits!`] modules in scope.
/// With the `iceoryx2` feature, iceoryx2's `ZeroCopySend` is derived (with `type_name`) and must
/// be in scope (its derive refers to the trait unqualified).
#[macro_export]
macro_rules! wire_message {
    (
        $(#[doc = $doc:literal])*
        #[type_name($type_name:literal)]
        #[ros(name = $ros:literal, stamp = $stamp:ident, tick = $tick:ident, constants = [$($consts:ident),* $(,)?])]
        pub struct $name:ident {
            $( $(#[doc = $fdoc:literal])* pub $field:ident : $ty:ty ),* $(,)?
        }
    ) => {
        $(#[doc = $doc])*
        #[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
        #[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend), type_name($type_name))]
        #[repr(C)]
        pub struct $name {
            $( $(#[doc = $fdoc])* pub $field: $ty ),*
        }

        impl $crate::msg::Message for $name {
            const ROS_NAME: &'static str = $ros;
            const DOC: &'static [&'static str] = &[$($doc),*];
            const FIELDS: &'static [$crate::msg::FieldDef] = &[
                $( $crate::msg::FieldDef {
                    name: stringify!($field),
                    ros_type: <$ty as $crate::msg::RosField>::ROS_TYPE,
                    array_len: <$ty as $crate::msg::RosField>::ARRAY_LEN,
                    doc: &[$($fdoc),*],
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
        }
    };
    (@tick $self:ident, none) => { None };
    (@tick $self:ident, $field:ident) => { Some($self.$field) };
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
        let ty = match f.array_len {
            Some(n) => format!("{}[{n}]", f.ros_type),
            None => f.ros_type.to_owned(),
        };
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
        #[ros(name = "flexjoint_msgs/msg/Test", stamp = stamp_ns, tick = none, constants = [test_bits])]
        pub struct TestMessage {
            /// Sequence.
            pub seq: u64,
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
        assert_eq!(lines[4], "int64 delta  # A signed count.");
        assert_eq!(lines[5], "bool on  # A switch.");
        assert_eq!(lines[6], "float64 tau_nm  # A value [Nm].");
        assert_eq!(lines[7], "float64[3] joints_nm  # Per joint [Nm].");
        assert_eq!(lines[8], "uint64 A=1  # The first.");
        assert_eq!(lines[9], "uint64 B=8  # The second (two lines).");
        assert!(s.contains("MSG: std_msgs/Header\n") && s.contains("MSG: builtin_interfaces/Time\n"), "{s}");
        assert_eq!((test_bits::A, test_bits::B), (1, 8));
        let m = TestMessage { seq: 4, stamp_ns: 9, ..Default::default() };
        assert_eq!((m.seq(), m.stamp_ns(), m.tick()), (4, 9, None));
    }

    #[test]
    fn header_splits_unix_time() {
        let h = Header::at(1_765_000_000_123_456_789);
        assert_eq!((h.sec, h.nanosec), (1_765_000_000, 123_456_789));
    }
}
