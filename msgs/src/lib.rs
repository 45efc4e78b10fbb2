//! flexjoint's wire vocabulary: what a process on the topics must agree on, and nothing else.
//!
//! - [`samples`]: the `#[repr(C)]` layouts of every topic (the wire contract), for any number of
//!   joints up to [`samples::MAX_JOINTS`].
//! - [`msg`]: the macros that declare a sample once (struct, iceoryx2 type name, ROS 2 `.msg`
//!   schema, its CDR form) and the [`msg::Message`] description the recorder reads.
//! - [`topics`]: the recorded topics and their channel names.
//! - [`instance`]: instance names, the namespace of one run.
//! - [`clock`]: CLOCK_MONOTONIC (every stamp on the wire) and absolute-deadline sleep.
//!
//! Why a crate of its own: a real joint driver written in Rust links this and `flexjoint-ipc`;
//! neither the config file (toml), the histograms nor JSON come with it. Everything above
//! (`flexjoint-common`: config, parameters, reports) re-exports these modules.
//!
//! No iceoryx2 unless the `iceoryx2` feature is on (it adds the samples' `ZeroCopySend` impls).
#![warn(missing_docs)]

pub mod clock;
pub mod instance;
pub mod msg;
pub mod samples;
pub mod topics;
