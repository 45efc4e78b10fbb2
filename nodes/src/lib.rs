//! The stack's processes, each a node: ports opened in one place, a loop on the shared real-time
//! runner (`flexjoint-rt`), the math of the crates below, a typed report at the end.
//!
//! - [`controller`]: the 1 kHz torque loop (real time, and lockstep) and its companion thread.
//! - [`plant`]: the simulated joints behind the sensor and command topics.
//! - [`logger`]: every topic of an instance into one MCAP file.
//! - [`bridge`]: every topic of an instance onto Zenoh.
//!
//! One stack for any number of joints: every process is written once and the paper's joint is
//! the case N = 1. What differs with the config — the plant's physics, the controller's outer
//! loop — is built by `flexjoint_sim::setup`; the processes never ask which.
//!
//! The math lives below, free of I/O: `flexjoint-controller` (PD, DOB, Q31, gravity compensation),
//! `flexjoint-plant-sim` (the joint, RK4, sensors, the plant's rules), `flexjoint-sim` (an arm's
//! physics, the set-up), `flexjoint-logger` (the MCAP recorder). A node adds only what needs the
//! operating system: ports, clock, scheduling, files.
#![warn(missing_docs)]

pub mod bridge;
pub mod controller;
pub mod logger;
pub mod plant;
pub mod topics;
