//! flexjoint's shared vocabulary: what every process must agree on.
//!
//! - [`samples`], [`msg`], [`topics`], [`clock`]: the wire vocabulary, re-exported from
//!   `flexjoint-msgs` (what a joint driver links, without this crate's toml and histograms).
//! - [`config`]: the stack's one TOML config, with the paper's Table 1 as defaults.
//! - [`metrics`]: the tracking metrics every command reports, defined once.
//! - [`timing`]: loop-timing histograms, percentile tables, `.hgrm` files.
//! - [`signals`]: SIGINT/SIGTERM as a flag the loops poll.
//! - [`report`]: every process report, typed once (written by the nodes, read by launch/report).
//! - [`alloc_count`]: a counting global allocator for the no-allocation tests.
//! - [`verdict`]: a run's verdict (OK, DEGRADED, FAILED) and its rules; [`cpu_time`]: the
//!   host's per-CPU steal and idle time, its cause.
//!
//! No iceoryx2 unless the `iceoryx2` feature is on (it adds the samples' `ZeroCopySend` impls):
//! the math crates (controller, plant-sim) and the recorder build without it. The topics over
//! iceoryx2 are `flexjoint-ipc`; the real-time runner is `flexjoint-rt`.
#![warn(missing_docs)]

pub mod alloc_count;
pub mod config;
pub mod cpu_time;
pub mod metrics;
pub mod params;
pub mod report;
pub mod signals;
pub mod timing;
pub mod verdict;

pub use flexjoint_msgs::{clock, msg, samples, topics};
