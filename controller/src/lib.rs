//! The torque controller: PD (eq. 11) with the paper's disturbance observer (eqs. 7-10).
//!
//! - [`qfilter`]: Q31 (eq. 10) and its Bode data (Fig. 3).
//! - [`dob`]: the nominal plant (eq. 8) and the DOB as one discrete 3-state filter.
//! - [`torque`]: reference, PD law, modes pd / pd+dob / pd+dob+ff, saturation, fault holding.
//! - [`cycle`]: one cycle in the stack's vocabulary for N joints (sensor sample in, command and
//!   state out): a [`TorqueController`] per joint under an outer loop — the paper's reference, or
//!   an arm's gravity compensation.
//! - [`arm`]: an arm's outer loop, gravity compensation from the controller's own
//!   `flexjoint_arm::ArmModel` (issue #18), and on top of it
//! - [`impedance`]: joint or Cartesian impedance with minimum-jerk moves (issue #28).
//!
//! Pure math in the stack's sample vocabulary: no iceoryx2, no MCAP, no CLI, no clock (the cycle is
//! handed the time). All of it is allocation-free after construction; the controller node
//! (`flexjoint-nodes`) runs [`cycle::ControlCycle::run`] inside its 1 kHz loop, and `flexjoint
//! simulate` runs the same code in-process.
#![warn(missing_docs)]

pub mod arm;
pub mod cycle;
pub mod dob;
pub mod impedance;
pub mod qfilter;
pub mod torque;

pub use arm::GravityCompensation;
pub use cycle::{ControlCycle, JointSpecs, JointsInput, OuterLoop};
pub use dob::{DisturbanceObserver, NominalPlant};
pub use impedance::Impedance;
pub use qfilter::QFilter;
pub use torque::{ControlInput, ControlOutput, TorqueController, TorqueReference};
