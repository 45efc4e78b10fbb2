//! The torque controller: PD (eq. 11) with the paper's disturbance observer (eqs. 7-10).
//!
//! - [`qfilter`]: Q31 (eq. 10) and its Bode data (Fig. 3).
//! - [`dob`]: the nominal plant (eq. 8) and the DOB as one discrete 3-state filter.
//! - [`torque`]: reference, PD law, modes pd / pd+dob / pd+dob+ff, saturation, fault holding.
//! - [`cycle`]: one cycle in the stack's vocabulary (sensor sample in, command and state out).
//! - [`floor`]: the same loop with an empty cycle: the machine's own latency floor (`bench floor`).
//! - [`background`]: `bench compare`'s optional keep-awake spinner and memory load.
//! - [`ipc_bench`]: the sensor → command round trip over iceoryx2, stack vs bare (`bench ipc`).
//! - [`process`]: the `flexjoint controller` process (the 1 kHz real-time loop, and lockstep).
//! - [`companion`]: the loop's normal-priority companion thread: the live timing summary and the
//!   validation of live parameter changes, handed over through wait-free rings.
//! - [`cyclictest`]: runs real cyclictest (Debian `rt-tests`) as `bench compare`'s reference and
//!   reads its JSON histogram.
//!
//! All of it is allocation-free after construction; the `flexjoint controller` process runs
//! [`torque::TorqueController::step`] inside its 1 kHz loop, and `flexjoint simulate` runs the
//! same code in-process.
#![warn(missing_docs)]

pub mod background;
pub mod companion;
pub mod cycle;
pub mod cyclictest;
pub mod dob;
pub mod floor;
pub mod ipc_bench;
pub mod process;
pub mod qfilter;
pub mod torque;

pub use cycle::ControlCycle;
pub use dob::{DisturbanceObserver, NominalPlant};
pub use qfilter::QFilter;
pub use torque::{ControlInput, ControlOutput, TorqueController, TorqueReference};
