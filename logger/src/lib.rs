//! The MCAP logger: records every topic of an instance to one MCAP file that Foxglove opens as is.
//!
//! - [`schema`]: ROS 2 `.msg` schemas from each sample's one declaration (`common::msg`), CDR
//!   encoding behind a `std_msgs/Header` through `cdr-encoding`, the `foxglove.Log` JSON schema.
//! - [`recorder`]: the MCAP file: channels, record fields on one Unix epoch, per-topic counts and
//!   sequence gaps, metadata and attachments, zstd chunks.
//! - [`process`]: the `flexjoint logger` process.
//! - [`reader`]: reading a recorded run back for `flexjoint report`.
#![warn(missing_docs)]

pub mod process;
pub mod reader;
pub mod recorder;
pub mod schema;
