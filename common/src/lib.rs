//! flexjoint's shared vocabulary: what every process must agree on.
//!
//! - [`samples`]: the `#[repr(C)]` layouts of every topic (the wire contract).
//! - [`services`]: service names, QoS, the instance namespace and one opener per service.
//! - [`config`]: the stack's one TOML config, with the paper's Table 1 as defaults.
//! - [`clock`]: CLOCK_MONOTONIC and absolute-deadline sleep.
//! - [`metrics`]: the tracking metrics every command reports, defined once.
//! - [`timing`]: loop-timing histograms, percentile tables, `.hgrm` files.
//! - [`wakeup`]: wait for the next tick (absolute timerfd) or an iceoryx2 event, whichever is first.
//! - [`events`]: text events (start, stop, faults) on stderr and on the events topic.
//! - [`signals`]: SIGINT/SIGTERM as a flag the loops poll.
//! - [`alloc_count`]: a counting global allocator for the no-allocation tests.
//! - [`runtime_dir`]: the owner-only runtime directory of the iceoryx2 registries and instance locks.
//! - [`rt`]: memory locking, CPU pinning and SCHED_FIFO, with a report of what was refused.
//!
//! A process of the stack does, in this order:
//! ```no_run
//! use flexjoint_common::{config::Config, services};
//! let cfg = Config::load(None)?;
//! let instance = services::Instance::new(&cfg.instance)?;
//! let node = instance.create_node("controller")?;
//! let sensor = services::open_sensor(&node)?;
//! let subscriber = sensor.subscriber_builder().create()?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

pub mod alloc_count;
pub mod clock;
pub mod config;
pub mod events;
pub mod metrics;
pub mod msg;
pub mod params;
pub mod rt;
pub mod runtime_dir;
pub mod samples;
pub mod services;
pub mod signals;
pub mod timing;
pub mod wakeup;
