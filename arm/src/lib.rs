//! `flexjoint-arm`: the dynamics of an N-joint serial arm with a flexible joint on every axis,
//! read from a URDF — pure math, no processes, no I/O but reading the URDF.
//!
//! Why a crate of its own: the paper's joint (`flexjoint-plant-sim`) is one axis of a torque-
//! sensing arm; a 7-axis arm couples its joints through the links' inertia, Coriolis and gravity
//! terms. The plant simulator (the truth) and the controller (its own model, for gravity
//! compensation and nominal inertias) both need these dynamics; this crate is the one place they
//! live, checked against Pinocchio (`tests/pinocchio.rs`).
//!
//! - [`urdf`]: URDF → [`ArmModel`] (the serial chain, fixed joints folded, others locked at 0);
//! - [`model`]: rigid-body dynamics, `M(q) q'' + C(q, q') q' + g(q) = tau`, by RNEA and CRBA,
//!   forward dynamics by Cholesky, energies — allocation-free with an [`ArmWorkspace`];
//! - [`flex`]: the reduced Spong flexible-joint arm ([`FlexibleArm`]), its state, derivative,
//!   RK4 step and total energy;
//! - [`contact`]: a plane the tip can touch ([`ContactPlane`]), its force entering through the
//!   tip Jacobian ([`ArmModel::tip_jacobian`], with the tip's forward kinematics);
//! - [`spatial`]: the 6-D spatial algebra those are written in.
//!
//! ```no_run
//! use flexjoint_arm::{ArmModel, ArmState, Chain, FlexJointParams, FlexibleArm, NoExternalTorques};
//!
//! let model = ArmModel::from_urdf_file("config/urdf/panda.urdf", &Chain::Auto)?.with_gravity_magnitude(9.81);
//! let mut ws = model.workspace(); // allocate once
//! let q = [0.0, -0.3, 0.0, -2.0, 0.0, 1.6, 0.8];
//! let mut g = [0.0; 7];
//! model.gravity_torques(&mut ws, &q, &mut g); // allocation-free from here on
//!
//! let joint = FlexJointParams {
//!     gear_ratio: 100.0,
//!     stiffness_nm_per_rad: 1e4,
//!     motor_inertia_kgm2: 1e-4,
//!     motor_damping_nms_per_rad: 0.0,
//!     link_damping_nms_per_rad: 0.0,
//! };
//! let mut arm = FlexibleArm::new(model, vec![joint; 7])?;
//! let mut x = ArmState::at_rest_unloaded(&q, arm.joints());
//! let tau_m = [0.0; 7];
//! arm.step(&mut x, 0.0, 1e-4, &tau_m, &mut NoExternalTorques)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

pub mod contact;
pub mod flex;
pub mod model;
pub mod spatial;
pub mod urdf;

pub use contact::{ContactError, ContactPlane};
pub use flex::{
    ArmEnergy, ArmState, ExternalTorques, FlexJointParams, FlexParamsError, FlexibleArm, NoExternalTorques,
};
pub use model::{ArmModel, ArmWorkspace, DEFAULT_GRAVITY_M_PER_S2, DynamicsError, JointInfo, JointLimits};
pub use urdf::{Chain, LoadError};
