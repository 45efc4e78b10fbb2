//! flexjoint's real-time runner: what every periodic loop of the stack shares.
//!
//! - [`session`]: memory locking and the CPU latency (PM QoS) request for the process, CPU pinning,
//!   SCHED_FIFO and timer slack for the loop thread, applied once, with a report of what was
//!   refused ([`RtSession`], [`RtReport`]).
//! - [`runner`]: the injected [`runner::Clock`] (CLOCK_MONOTONIC in production, a mock in tests)
//!   and the absolute-deadline [`runner::Grid`] with skip-and-count: the timing rules of every
//!   loop, testable without real time.
//! - [`wakeup`]: wait for the next tick (absolute timerfd) or an event descriptor, whichever is
//!   first.
//!
//! - [`doctor`]: the host checked for what would hurt the loop (`flexjoint doctor`).
//!
//! No iceoryx2 here: the loops' ports are the nodes' business (`flexjoint-nodes`).
#![warn(missing_docs)]

pub mod doctor;
pub mod runner;
pub mod session;
pub mod wakeup;

pub use session::{CpuLatencyState, RtReport, RtSession};
