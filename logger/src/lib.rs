//! The MCAP logger: records every topic of an instance to one MCAP file that Foxglove opens as is.
//!
//! - [`schema`]: ROS 2 `.msg` schemas from each sample's one declaration (`common::msg`), CDR
//!   encoding behind a `std_msgs/Header` through `cdr-encoding` (`/log` is the `foxglove` SDK's
//!   own `foxglove.Log`, protobuf, schema and encoding from the SDK: [`foxglove_log`]).
//! - [`recorder`]: the MCAP file: channels, record fields on one Unix epoch, per-topic counts and
//!   sequence gaps, metadata and attachments, zstd chunks.
//! - [`layout`]: Foxglove layouts, made for a run's joints (one, or an arm's N).
//! - [`reader`]: reading a recorded run back for `flexjoint report`, every joint's metrics and
//!   per-sample trace.
//! - [`scene`]: an arm in Foxglove's 3D panel (`/tf`, `/arm/scene`), from the recorded truth.
//! - [`foxglove_log`]: the `/log` channel's `foxglove.Log` schema and encoding, from the SDK
//!   (its message types only: no WebSocket server, no tokio).
//!
//! No iceoryx2 here: the logger node (`flexjoint-nodes`) subscribes and feeds the recorder, so
//! a recorder fed from elsewhere (a network bridge) writes the same file.
#![warn(missing_docs)]

pub mod foxglove_log;
pub mod layout;
pub mod reader;
pub mod recorder;
pub mod replay_file;
pub mod scene;
pub mod schema;
