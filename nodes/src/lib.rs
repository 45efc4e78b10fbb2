//! The stack's processes, each a node: ports opened in one place, a loop on the shared real-time
//! runner (`flexjoint-rt`), the math of the crates below, a typed report at the end.
//!
//! - [`controller`]: the 1 kHz torque loop (real time, and lockstep) and its companion thread.
//! - [`plant`]: the simulated joint behind the sensor and command topics.
//! - [`logger`]: every topic of an instance into one MCAP file.
//! - [`arm`]: the same plant and controller processes for an N-joint arm (`[arm]` configs), on
//!   the arm's topics; `plant::run` and `controller::run` hand an `[arm]` config to them.
//!
//! The math lives below, free of I/O: `flexjoint-controller` (PD, DOB, Q31), `flexjoint-plant-sim`
//! (the joint, RK4, sensors), `flexjoint-logger` (the MCAP recorder). A node adds only what needs
//! the operating system: ports, clock, scheduling, files.
#![warn(missing_docs)]

pub mod arm;
pub mod bridge;
pub mod controller;
pub mod logger;
pub mod plant;
pub mod topics;
