//! flexjoint's shared vocabulary: what every process must agree on.
//!
//! - [`samples`]: the `#[repr(C)]` layouts of every topic (the wire contract).
//! - [`config`]: the stack's one TOML config, with the paper's Table 1 as defaults.
//! - [`clock`]: CLOCK_MONOTONIC and absolute-deadline sleep.
//! - [`metrics`]: the tracking metrics every command reports, defined once.
//! - [`timing`]: loop-timing histograms, percentile tables, `.hgrm` files.
//! - [`signals`]: SIGINT/SIGTERM as a flag the loops poll.
//! - [`report`]: every process report, typed once (written by the nodes, read by launch/report).
//! - [`alloc_count`]: a counting global allocator for the no-allocation tests.
//!
//! No iceoryx2 unless the `iceoryx2` feature is on (it adds the samples' `ZeroCopySend` impls):
//! the math crates (controller, plant-sim) and the recorder build without it. The topics over
//! iceoryx2 are `flexjoint-ipc`; the real-time runner is `flexjoint-rt`.
#![warn(missing_docs)]

pub mod alloc_count;
pub mod clock;
pub mod config;
pub mod metrics;
pub mod msg;
pub mod params;
pub mod report;
pub mod samples;
pub mod signals;
pub mod timing;
pub mod topics;
