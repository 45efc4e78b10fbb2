//! The processes of an N-joint arm (`[arm]` configs, issue #18): the simulated arm behind the
//! arm's sensor and command topics ([`plant`]) and the per-joint PD (+ DOB) with gravity
//! compensation at 1 kHz ([`controller`]).
//!
//! Why separate nodes and not the one-joint ones made generic: the one-joint stack's samples, its
//! live tuning and its lockstep equality with `simulate` are the paper's reproduction and must not
//! move; the arm speaks its own topics (`/arm/sensor`, `/arm/command`, ..., every joint in one
//! sample of fixed capacity [`ARM_MAX_JOINTS`](flexjoint_common::samples::ARM_MAX_JOINTS)). What
//! the two share is shared code: the controller's real-time and lockstep loops
//! (`controller::stack_loop`: the rules for a stale sensor, a silent plant, a late sample, what
//! the execution time includes), the runner (`Grid`, `run_periodic`, `RtSession`), the counters,
//! the companion thread for the live timing summary, the one-commander rule and the plant's wait
//! for its peers, the reports.
//!
//! Not yet for the arm: live parameter changes (refused with a reason).

pub mod controller;
pub mod plant;
