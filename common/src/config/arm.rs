//! `[arm]` and its `[[arm.joint]]` tables: an N-joint arm from a URDF instead of `[joint]`.
//!
//! Why a section of its own: the arm replaces the paper's one joint (each `[[arm.joint]]` has its
//! own physics, gains and disturbance) and is optional; without it the 1-DOF stack runs unchanged.
//! What can be checked without the URDF is checked here (the arm-only `[scenario]` keys against
//! the number of joints by `Config::validate`); the rest where the URDF is loaded.

use super::ConfigError;
use super::check::{invalid, non_negative};
use super::impedance::CartesianParams;
use serde::{Deserialize, Serialize};

/// An arm of N flexible joints whose links come from a URDF (issue #18, docs/ARM.md).
///
/// With `[arm]` the plant is `flexjoint_arm::FlexibleArm` and the controller runs the paper's PD
/// (+ DOB) on every joint; `[joint]` and `[disturbance]` do not apply (each `[[arm.joint]]` has its
/// own), the `[controller]` table gives the shared settings (mode, discretisation, torque-rate
/// source, limits) and the defaults of the per-joint gains. The checks that need the URDF (it can
/// be read, it has as many joints as there are `[[arm.joint]]` tables) are made where the URDF is
/// loaded (`flexjoint_sim::setup`), with the same key-naming errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmParams {
    /// The URDF file, relative to the config file (resolved by
    /// [`Config::from_file`](super::Config::from_file)).
    pub urdf: String,
    /// g, gravity acceleration [m/s^2], along the URDF root frame's -z.
    #[serde(default = "default_gravity_m_per_s2")]
    pub gravity_m_per_s2: f64,
    /// The chain's last link; "" = the chain down to the last revolute joint (one branch only).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub tip_link: String,
    /// Stop the plant (safety stop, zero torque) when a joint leaves the URDF's `<limit>`
    /// position range or exceeds its `velocity`. `false` only for studies that must compare
    /// control laws over the same interval even where one lets the arm run past its limits.
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub enforce_urdf_limits: bool,
    /// The controller's gravity compensation for sample k is computed at the end of cycle k−1, at
    /// the predicted angles q + T q', so the sample-to-command path does not hold the rigid-body
    /// model (`flexjoint_controller::arm`); so are a Cartesian impedance's tip pose and Jacobian,
    /// corrected to the sample's angles to first order (`flexjoint_controller::impedance`).
    /// `false`: g(q_k) and the kinematics of the sample itself, inside the path.
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub predict_gravity: bool,
    /// The Cartesian impedance of the `cartesian-*` scenarios (`[arm.cartesian]`).
    #[serde(default, skip_serializing_if = "CartesianParams::is_default")]
    pub cartesian: CartesianParams,
    /// One table per revolute joint of the chain, in chain order (`[[arm.joint]]`).
    #[serde(rename = "joint", default)]
    pub joints: Vec<ArmJointParams>,
}

fn yes() -> bool {
    true
}

fn is_true(b: &bool) -> bool {
    *b
}

fn default_gravity_m_per_s2() -> f64 {
    9.81
}

/// One flexible joint of the arm: the physics (names of the `[joint]` keys; the link's inertia
/// comes from the URDF) and its controller settings (names of the `[controller]` keys; a missing
/// one takes the `[controller]` value).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmJointParams {
    /// n, gear ratio motor:link [-].
    pub gear_ratio: f64,
    /// K, joint (torque sensor) stiffness [Nm/rad].
    pub stiffness_nm_per_rad: f64,
    /// J_m, rotor inertia on the motor side [kg m^2].
    pub motor_inertia_kgm2: f64,
    /// B_m, motor viscous friction [Nm s/rad].
    #[serde(default)]
    pub motor_damping_nms_per_rad: f64,
    /// B_l, link viscous friction [Nm s/rad].
    #[serde(default)]
    pub link_damping_nms_per_rad: f64,
    /// Kp of this joint's PD, eq. (11); default `controller.kp`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kp: Option<f64>,
    /// Kd of this joint's PD [s]; default `controller.kd_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kd_s: Option<f64>,
    /// Jn, the DOB's nominal link inertia [kg m^2]; default: the diagonal entry M_ii of the
    /// controller's own mass matrix at the nominal pose `scenario.initial_link_angles_rad`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nominal_link_inertia_kgm2: Option<f64>,
    /// fc of this joint's Q31 filter, eq. (10) [s]; default `controller.q_filter_time_constant_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_filter_time_constant_s: Option<f64>,
    /// A load torque on this joint's motor shaft, rho_m(t) = offset + amplitude sin(frequency t)
    /// (the `motor` placement of `[disturbance]`): constant part [Nm].
    #[serde(default, skip_serializing_if = "is_zero")]
    pub disturbance_offset_nm: f64,
    /// Its amplitude [Nm].
    #[serde(default, skip_serializing_if = "is_zero")]
    pub disturbance_amplitude_nm: f64,
    /// Its angular frequency [rad/s].
    #[serde(default, skip_serializing_if = "is_zero")]
    pub disturbance_frequency_rad_per_s: f64,
    /// K_q,i, this joint's stiffness in the joint impedance of scenarios `hold` and `joint-move`
    /// [Nm/rad] (needed by them; no default: it depends on the arm and the task).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub impedance_stiffness_nm_per_rad: Option<f64>,
    /// D_q,i, its damping [Nm s/rad]; default 2 sqrt(K_q,i M_ii), M_ii at the nominal pose
    /// (a critically damped joint when the others are still).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub impedance_damping_nms_per_rad: Option<f64>,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl ArmParams {
    /// The `[arm]` table and every `[[arm.joint]]`, against the control period `period_s`
    /// (`timing.period_s`, already validated): a URDF is named, gravity is non-negative, there are
    /// 1 ..= `MAX_JOINTS` joints, each valid.
    pub(super) fn validate(&self, period_s: f64) -> Result<(), ConfigError> {
        if self.urdf.is_empty() {
            return Err(invalid("arm.urdf", "\"\"", "a URDF file (relative to the config file)"));
        }
        non_negative("arm.gravity_m_per_s2", self.gravity_m_per_s2)?;
        let n = self.joints.len();
        if n == 0 {
            return Err(invalid(
                "arm.joint",
                "no [[arm.joint]] table",
                "one [[arm.joint]] table per revolute joint of the chain",
            ));
        }
        if n > crate::samples::MAX_JOINTS {
            return Err(invalid(
                "arm.joint",
                format!("{n} [[arm.joint]] tables"),
                &format!("at most {} joints (the samples' fixed capacity)", crate::samples::MAX_JOINTS),
            ));
        }
        for (i, j) in self.joints.iter().enumerate() {
            j.validate(i + 1, period_s)?;
        }
        self.cartesian.validate()
    }
}

impl ArmJointParams {
    /// Every value of the `[[arm.joint]]` table number `joint` (1 ..= N, in file order), against
    /// the control period `period_s`; errors name `arm.joint[{joint}].<key>`.
    fn validate(&self, joint: usize, period_s: f64) -> Result<(), ConfigError> {
        let bad = |field: &'static str, value: f64, allowed: &str| ConfigError::InvalidArmJoint {
            joint,
            field,
            value: value.to_string(),
            allowed: allowed.to_owned(),
        };
        let pos = "a finite number > 0";
        let nonneg = "a finite number >= 0";
        let (lo, hi) = super::check::GEAR_RATIO_RANGE;
        if !(self.gear_ratio.is_finite() && (lo..=hi).contains(&self.gear_ratio)) {
            return Err(bad(
                "gear_ratio",
                self.gear_ratio,
                &format!("{lo} ..= {hi} (direct drive to the largest gearboxes)"),
            ));
        }
        for (field, v) in
            [("stiffness_nm_per_rad", self.stiffness_nm_per_rad), ("motor_inertia_kgm2", self.motor_inertia_kgm2)]
        {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, v, pos));
            }
        }
        for (field, v) in [
            ("motor_damping_nms_per_rad", self.motor_damping_nms_per_rad),
            ("link_damping_nms_per_rad", self.link_damping_nms_per_rad),
            ("kp", self.kp.unwrap_or(0.0)),
            ("kd_s", self.kd_s.unwrap_or(0.0)),
            ("disturbance_frequency_rad_per_s", self.disturbance_frequency_rad_per_s),
            ("impedance_stiffness_nm_per_rad", self.impedance_stiffness_nm_per_rad.unwrap_or(0.0)),
            ("impedance_damping_nms_per_rad", self.impedance_damping_nms_per_rad.unwrap_or(0.0)),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, v, nonneg));
            }
        }
        for (field, v) in [
            ("disturbance_offset_nm", self.disturbance_offset_nm),
            ("disturbance_amplitude_nm", self.disturbance_amplitude_nm),
        ] {
            if !v.is_finite() {
                return Err(bad(field, v, "a finite number"));
            }
        }
        if let Some(v) = self.nominal_link_inertia_kgm2
            && !(v.is_finite() && v > 0.0)
        {
            return Err(bad(
                "nominal_link_inertia_kgm2",
                v,
                "a finite number > 0 (or absent: M_ii at the nominal pose)",
            ));
        }
        if let Some(v) = self.q_filter_time_constant_s
            && !(v.is_finite() && v >= period_s && v <= 10.0)
        {
            return Err(bad("q_filter_time_constant_s", v, &format!("timing.period_s ({period_s} s) ..= 10 s")));
        }
        Ok(())
    }
}
