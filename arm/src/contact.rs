//! An environment the arm's tip can touch: a plane with stiffness and damping (issue #28).
//!
//! # Model
//! The plane is `{x : n·x = d}` in the base frame, n its unit normal pointing to the free side.
//! A point p of the tip is `pen = d − n·p` deep in it (positive in contact). The plane pushes back
//! along n with a spring and a damper in parallel (Kelvin–Voigt), and never pulls:
//!
//! ```text
//! F = n · max(0, k pen − c n·v)     if pen > 0,   else 0
//! ```
//!
//! with v the point's velocity (−n·v is the rate of penetration). No friction: the force is
//! normal, so the tip slides freely along the plane. The spring stores `½ k pen²`, which
//! [`crate::flex::ArmEnergy`] counts, so with c = 0 and no other damping the arm's total energy
//! stays constant through an impact (tested); the damper dissipates.
//!
//! # Where it enters the dynamics
//! At the origin of the tip link's frame (the point `simulate --csv` reports as `ee_*_m`): the
//! link side of the arm gets the generalised force `Jᵥ(q)ᵀ F`, Jᵥ the linear rows of the tip
//! Jacobian ([`crate::ArmModel::tip_jacobian`]), evaluated at every RK4 stage from that stage's
//! q and q' ([`crate::FlexibleArm::set_contact`]).

use flexjoint_common::config::ContactParams;
use nalgebra::Vector3;

/// A plane the tip can push on (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactPlane {
    normal: Vector3<f64>,
    offset_m: f64,
    stiffness_n_per_m: f64,
    damping_ns_per_m: f64,
}

/// A plane that cannot be built.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ContactError {
    /// The normal is zero or not finite.
    #[error("the contact plane's normal {normal:?} must be a finite, non-zero vector")]
    Normal {
        /// The normal given.
        normal: [f64; 3],
    },
    /// A point, stiffness or damping out of range.
    #[error("the contact plane's {key} = {value} is out of range ({range})")]
    OutOfRange {
        /// The parameter.
        key: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        range: &'static str,
    },
}

impl ContactPlane {
    /// The plane through `point_m` with normal `normal` (pointing to the free side; normalised
    /// here), stiffness k [N/m] (> 0) and damping c [N s/m] (>= 0), in the base frame.
    pub fn new(
        normal: [f64; 3],
        point_m: [f64; 3],
        stiffness_n_per_m: f64,
        damping_ns_per_m: f64,
    ) -> Result<Self, ContactError> {
        let n = Vector3::from(normal);
        let norm = n.norm();
        if !(norm.is_finite() && norm > 0.0) {
            return Err(ContactError::Normal { normal });
        }
        if let Some(&bad) = point_m.iter().find(|x| !x.is_finite()) {
            return Err(ContactError::OutOfRange { key: "point_m", value: bad, range: "finite" });
        }
        if !(stiffness_n_per_m.is_finite() && stiffness_n_per_m > 0.0) {
            return Err(ContactError::OutOfRange { key: "stiffness_n_per_m", value: stiffness_n_per_m, range: "> 0" });
        }
        if !(damping_ns_per_m.is_finite() && damping_ns_per_m >= 0.0) {
            return Err(ContactError::OutOfRange { key: "damping_ns_per_m", value: damping_ns_per_m, range: ">= 0" });
        }
        let normal = n / norm;
        Ok(Self { normal, offset_m: normal.dot(&Vector3::from(point_m)), stiffness_n_per_m, damping_ns_per_m })
    }

    /// The plane a config's `[plant.contact]` describes: the one way the plant, the stability
    /// rule and the 3D view build it, so the three never read the section differently.
    pub fn from_params(c: &ContactParams) -> Result<Self, ContactError> {
        Self::new(c.normal, c.point_m, c.stiffness_n_per_m, c.damping_ns_per_m)
    }

    /// The unit normal (towards the free side).
    pub fn normal(&self) -> &Vector3<f64> {
        &self.normal
    }

    /// d of `n·x = d` [m].
    pub fn offset_m(&self) -> f64 {
        self.offset_m
    }

    /// k [N/m].
    pub fn stiffness_n_per_m(&self) -> f64 {
        self.stiffness_n_per_m
    }

    /// How deep point `p` is in the plane [m] (positive in contact, negative on the free side).
    pub fn penetration_m(&self, p: &Vector3<f64>) -> f64 {
        self.offset_m - self.normal.dot(p)
    }

    /// The force the plane applies to a point at `p` moving at `v` [N], in the base frame.
    pub fn force_n(&self, p: &Vector3<f64>, v: &Vector3<f64>) -> Vector3<f64> {
        let pen = self.penetration_m(p);
        if pen <= 0.0 {
            return Vector3::zeros();
        }
        let push = self.stiffness_n_per_m * pen - self.damping_ns_per_m * self.normal.dot(v);
        self.normal * push.max(0.0)
    }

    /// The energy stored in the plane's spring by a point at `p` [J].
    pub fn energy_j(&self, p: &Vector3<f64>) -> f64 {
        let pen = self.penetration_m(p).max(0.0);
        0.5 * self.stiffness_n_per_m * pen * pen
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plane_pushes_along_its_normal_only_in_contact_and_never_pulls() {
        // The floor z = 0.1, normal given unnormalised.
        let p = ContactPlane::new([0.0, 0.0, 2.0], [0.3, -0.2, 0.1], 5000.0, 20.0).unwrap();
        assert_eq!(p.offset_m(), 0.1);
        let at = |z: f64| Vector3::new(0.5, 0.5, z);
        assert_eq!(p.force_n(&at(0.11), &Vector3::zeros()), Vector3::zeros());
        // 2 mm deep at rest: k pen.
        let f = p.force_n(&at(0.098), &Vector3::zeros());
        assert!((f - Vector3::new(0.0, 0.0, 5000.0 * 0.002)).norm() < 1e-9, "{f}");
        // Moving in at 0.1 m/s adds c v; leaving fast would pull: clipped to zero.
        let f = p.force_n(&at(0.098), &Vector3::new(0.0, 0.0, -0.1));
        assert!((f.z - (10.0 + 2.0)).abs() < 1e-9, "{f}");
        assert_eq!(p.force_n(&at(0.098), &Vector3::new(0.0, 0.0, 1.0)), Vector3::zeros());
        // Sliding along the plane changes nothing (no friction).
        assert_eq!(p.force_n(&at(0.098), &Vector3::new(3.0, -1.0, 0.0)), p.force_n(&at(0.098), &Vector3::zeros()));
        assert!((p.energy_j(&at(0.098)) - 0.5 * 5000.0 * 4e-6).abs() < 1e-12);
        assert_eq!(p.energy_j(&at(0.2)), 0.0);
    }

    #[test]
    fn a_bad_plane_is_refused_naming_the_key() {
        assert!(matches!(ContactPlane::new([0.0; 3], [0.0; 3], 1.0, 0.0), Err(ContactError::Normal { .. })));
        let e = ContactPlane::new([0.0, 0.0, 1.0], [0.0; 3], 0.0, 0.0).unwrap_err();
        assert!(e.to_string().contains("stiffness_n_per_m"), "{e}");
        let e = ContactPlane::new([0.0, 0.0, 1.0], [0.0; 3], 1.0, -1.0).unwrap_err();
        assert!(e.to_string().contains("damping_ns_per_m"), "{e}");
        let e = ContactPlane::new([0.0, 0.0, 1.0], [f64::NAN, 0.0, 0.0], 1.0, 0.0).unwrap_err();
        assert!(e.to_string().contains("point_m"), "{e}");
    }

    /// `[plant.contact]`'s fields reach the plane each in its place (a normal and a point that
    /// give different planes if swapped, a damping that differs from the stiffness).
    #[test]
    fn a_configs_contact_section_is_the_plane_it_describes() {
        let c = ContactParams {
            point_m: [0.3, -0.2, 0.1],
            normal: [0.0, 0.0, 2.0],
            stiffness_n_per_m: 5000.0,
            damping_ns_per_m: 20.0,
        };
        let p = ContactPlane::from_params(&c).unwrap();
        assert_eq!(p, ContactPlane::new([0.0, 0.0, 2.0], [0.3, -0.2, 0.1], 5000.0, 20.0).unwrap());
        assert_eq!(p.offset_m(), 0.1);
        let bad = ContactParams { stiffness_n_per_m: -1.0, ..c };
        assert!(ContactPlane::from_params(&bad).unwrap_err().to_string().contains("stiffness_n_per_m"));
    }
}
