//! `[joint]`: the paper's one flexible joint (Table 1).
//!
//! Why a section of its own: the plant simulator takes these values as the truth and the
//! controller as its model, so both read them from here; an `[arm]` config has one
//! `[[arm.joint]]` table per joint instead (`arm.rs`).

use super::ConfigError;
use super::check::{non_negative, positive, range};
use serde::{Deserialize, Serialize};

/// Physical parameters of the one-degree-of-freedom flexible joint, paper Table 1.
///
/// The simulator takes them as the truth; the controller takes them as its model, except the link
/// inertia, for which it uses [`ControllerParams::nominal_link_inertia_kgm2`] (the paper's Jn).
///
/// [`ControllerParams::nominal_link_inertia_kgm2`]: super::ControllerParams::nominal_link_inertia_kgm2
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JointParams {
    /// ks, joint (torque sensor) stiffness [Nm/rad]. Table 1 prints "114 kNm/rad".
    pub stiffness_nm_per_rad: f64,
    /// m, link mass [kg].
    pub link_mass_kg: f64,
    /// n, gear ratio motor:link [-].
    pub gear_ratio: f64,
    /// l, link length (pivot to centre of mass) [m].
    pub link_length_m: f64,
    /// Jl, link inertia about the pivot [kg m^2].
    pub link_inertia_kgm2: f64,
    /// Jm, motor (rotor) inertia [kg m^2].
    pub motor_inertia_kgm2: f64,
    /// bm, motor viscous friction [Nm s/rad].
    pub motor_damping_nms_per_rad: f64,
    /// bl, link viscous friction [Nm s/rad]. Not in the paper (0 there); see docs/PHYSICS.md on
    /// the link-pendulum mode under PD+DOB.
    pub link_damping_nms_per_rad: f64,
    /// g, gravity acceleration [m/s^2].
    pub gravity_m_per_s2: f64,
}

impl Default for JointParams {
    fn default() -> Self {
        Self {
            stiffness_nm_per_rad: 114_000.0,
            link_mass_kg: 3.6,
            gear_ratio: 300.0,
            link_length_m: 0.5,
            link_inertia_kgm2: 0.2219,
            motor_inertia_kgm2: 0.004,
            motor_damping_nms_per_rad: 0.001,
            link_damping_nms_per_rad: 0.0,
            gravity_m_per_s2: 9.81,
        }
    }
}

impl JointParams {
    /// Every value of `[joint]`: the physical constants are positive, the dampings and gravity
    /// non-negative.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        positive("joint.stiffness_nm_per_rad", self.stiffness_nm_per_rad)?;
        positive("joint.link_mass_kg", self.link_mass_kg)?;
        let (lo, hi) = super::check::GEAR_RATIO_RANGE;
        range(
            "joint.gear_ratio",
            self.gear_ratio,
            lo,
            hi,
            &format!("{lo} ..= {hi} (direct drive to the largest gearboxes)"),
        )?;
        positive("joint.link_length_m", self.link_length_m)?;
        positive("joint.link_inertia_kgm2", self.link_inertia_kgm2)?;
        positive("joint.motor_inertia_kgm2", self.motor_inertia_kgm2)?;
        non_negative("joint.motor_damping_nms_per_rad", self.motor_damping_nms_per_rad)?;
        non_negative("joint.link_damping_nms_per_rad", self.link_damping_nms_per_rad)?;
        non_negative("joint.gravity_m_per_s2", self.gravity_m_per_s2)
    }
}
