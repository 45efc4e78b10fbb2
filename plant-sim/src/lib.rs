//! The plant: the paper's one-degree-of-freedom flexible joint (eqs. 1-3) and its sensors.
//!
//! - [`joint`]: the model (with the tau/n correction of eq. 2), the disturbance and the RK4
//!   integrator with zero-order-held motor torque.
//! - [`sensors`]: torque sensor and encoders, ideal or with seeded noise and quantisation.
//! - [`plant`]: a plant as the stack sees it — sensor samples out, motor commands in, the
//!   command watchdog — for any [`PlantModel`] (the paper's joint here, [`JointPlant`]; an arm's
//!   in `flexjoint-sim`), with actuator clamps, safety limits and a safe state.
//!
//! Pure physics: no iceoryx2, no MCAP, no CLI, no clock (time is the simulated time). The plant
//! node (`flexjoint-nodes`) runs this library unchanged; so does `flexjoint simulate`.
#![warn(missing_docs)]

pub mod joint;
pub mod plant;
pub mod sensors;

pub use joint::{Disturbance, FlexibleJoint, Jacobian, JointModel, JointState};
pub use plant::{CommandWatchdog, JointPlant, Plant, PlantModel, SafetyStop};
pub use sensors::{JointSensors, SensorReading};
