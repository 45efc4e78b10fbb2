//! The plant: the paper's one-degree-of-freedom flexible joint (eqs. 1-3) and its sensors.
//!
//! - [`joint`]: the model (with the tau/n correction of eq. 2), the disturbance and the RK4
//!   integrator with zero-order-held motor torque.
//! - [`sensors`]: torque sensor and encoders, ideal or with seeded noise and quantisation.
//! - [`plant`]: the joint as the stack sees it — sensor samples out, motor commands in, with an
//!   actuator clamp and safety limits.
//!
//! Pure physics: no iceoryx2, no MCAP, no CLI, no clock (time is the simulated time). The plant
//! node (`flexjoint-nodes`) runs this library unchanged; so does `flexjoint simulate`.
#![warn(missing_docs)]

pub mod joint;
pub mod plant;
pub mod sensors;

pub use joint::{Disturbance, FlexibleJoint, Jacobian, JointModel, JointState};
pub use plant::{PlantSim, SafetyStop};
pub use sensors::{JointSensors, SensorReading};
