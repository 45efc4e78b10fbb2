//! The timing benchmarks of `flexjoint bench`, next to (not inside) the nodes they measure.
//!
//! - [`floor`]: the controller's loop with an empty cycle: the machine's own latency floor.
//! - [`ipc`]: the sensor → command round trip over iceoryx2, the stack's ports vs bare iceoryx2.
//! - [`background`]: `bench compare`'s optional keep-awake spinner and memory load.
//! - [`cyclictest`]: runs real cyclictest (Debian `rt-tests`) as `bench compare`'s reference and
//!   reads its JSON histogram.
#![warn(missing_docs)]

pub mod background;
pub mod cyclictest;
pub mod floor;
pub mod ipc;
