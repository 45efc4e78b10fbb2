//! The arm's compliant outer loops and what the tip can touch (issue #28): `[arm.cartesian]`, the
//! Cartesian impedance; the per-joint `impedance_*` keys of `[[arm.joint]]`, the joint impedance;
//! the scenario keys of a move; and `[plant.contact]`, a plane in the simulated world.
//!
//! Why here: the controller (`flexjoint_controller::impedance`) and the plant
//! (`flexjoint_sim::arm`) read these values, and the config is the one place that says what they
//! mean and checks them. The contact plane belongs to the plant's section: the controller never
//! knows where the world is, it only feels it through the joint torques.

use super::ConfigError;
use super::check::{invalid, non_negative, positive};
use serde::{Deserialize, Serialize};

/// `[arm.cartesian]`: the Cartesian impedance at the tip link (scenarios `cartesian-hold` and
/// `cartesian-move`),
/// `τd = g(q) + Jᵀ(q) [K (x_ref − x) − D (ẋ − ẋ_ref)] + (1 − Jᵀ J⁺ᵀ) [K_n (q_start − q) − D_n q']`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CartesianParams {
    /// K, translational stiffness of the tip, the same on x, y and z [N/m].
    pub stiffness_n_per_m: f64,
    /// Rotational stiffness of the tip's orientation about each axis [Nm/rad]; 0 leaves the
    /// orientation free (an arm of fewer than 6 joints cannot hold both).
    pub rotational_stiffness_nm_per_rad: f64,
    /// ζ of every Cartesian axis: D_i = 2 ζ sqrt(K_i Λ_i), Λ_i the arm's apparent mass (inertia) at
    /// the tip along axis i at the nominal pose, 1 / (J M⁻¹ Jᵀ)_ii.
    pub damping_ratio: f64,
    /// K_n, the null-space stiffness towards the start pose, per joint [Nm/rad] (arms of more than 6
    /// joints: it keeps the elbow from drifting without disturbing the tip).
    pub nullspace_stiffness_nm_per_rad: f64,
    /// ζ of the null-space motion: D_n,i = 2 ζ sqrt(K_n M_ii) at the nominal pose.
    pub nullspace_damping_ratio: f64,
}

impl Default for CartesianParams {
    fn default() -> Self {
        Self {
            stiffness_n_per_m: 1000.0,
            rotational_stiffness_nm_per_rad: 50.0,
            damping_ratio: 1.0,
            nullspace_stiffness_nm_per_rad: 5.0,
            nullspace_damping_ratio: 1.0,
        }
    }
}

impl CartesianParams {
    pub(super) fn is_default(&self) -> bool {
        *self == Self::default()
    }

    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        positive("arm.cartesian.stiffness_n_per_m", self.stiffness_n_per_m)?;
        non_negative("arm.cartesian.rotational_stiffness_nm_per_rad", self.rotational_stiffness_nm_per_rad)?;
        non_negative("arm.cartesian.damping_ratio", self.damping_ratio)?;
        non_negative("arm.cartesian.nullspace_stiffness_nm_per_rad", self.nullspace_stiffness_nm_per_rad)?;
        non_negative("arm.cartesian.nullspace_damping_ratio", self.nullspace_damping_ratio)
    }
}

/// `[plant.contact]`: a plane the arm's tip can push on, in the URDF's root frame (the simulated
/// world; `flexjoint_arm::contact`). Arm only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactParams {
    /// A point of the plane [m].
    pub point_m: [f64; 3],
    /// Its normal, pointing to the free side (normalised when loaded) [-]; default up, +z.
    #[serde(default = "up")]
    pub normal: [f64; 3],
    /// k, the plane's stiffness [N/m].
    pub stiffness_n_per_m: f64,
    /// c, its damping [N s/m] (default 0).
    #[serde(default)]
    pub damping_ns_per_m: f64,
}

fn up() -> [f64; 3] {
    [0.0, 0.0, 1.0]
}

impl ContactParams {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        if self.point_m.iter().any(|x| !x.is_finite()) {
            return Err(invalid("plant.contact.point_m", format!("{:?}", self.point_m), "three finite numbers [m]"));
        }
        let norm = self.normal.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(norm.is_finite() && norm > 0.0) {
            return Err(invalid("plant.contact.normal", format!("{:?}", self.normal), "a finite, non-zero vector"));
        }
        positive("plant.contact.stiffness_n_per_m", self.stiffness_n_per_m)?;
        non_negative("plant.contact.damping_ns_per_m", self.damping_ns_per_m)
    }
}
