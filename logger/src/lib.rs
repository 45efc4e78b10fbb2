//! The MCAP logger: records every topic of an instance to one MCAP file that Foxglove opens as is.
//!
//! - [`schema`]: ROS 2 `.msg` schemas from each sample's one declaration (`common::msg`), CDR
//!   encoding behind a `std_msgs/Header` through `cdr-encoding` (`/log` is the `foxglove` SDK's
//!   own `foxglove.Log`, protobuf, from `flexjoint_live::foxglove_log`).
//! - [`recorder`]: the MCAP file: channels, record fields on one Unix epoch, per-topic counts and
//!   sequence gaps, metadata and attachments, zstd chunks.
//! - [`process`]: the `flexjoint logger` process.
//! - [`live`]: its optional live view (`--live`): the Foxglove WebSocket server of `flexjoint-live`
//!   fed with every message the file gets, and live tuning bridged to the controller.
//! - [`reader`]: reading a recorded run back for `flexjoint report`.
#![warn(missing_docs)]

pub mod live;
pub mod process;
pub mod reader;
pub mod recorder;
pub mod schema;
