//! Spatial (6-D) vector algebra in Featherstone's Plücker coordinates, written out on 3-vectors.
//!
//! Why written out: the recursive algorithms ([`crate::model`]) apply a transform or an inertia to a
//! 6-vector a few dozen times per call. As dense 6x6 products that is 36 multiply-adds each, most of
//! them with known zero blocks; the 3x3 forms below do the same work in about a third of the flops
//! and keep every value on the stack (nothing here allocates). Each type also has a `to_matrix`
//! that builds the textbook 6x6 matrix, and the unit tests check the short forms against it.
//!
//! Conventions (R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008, ch. 2):
//! - a motion vector (velocity, acceleration) is `[ω; v]`: angular part first, then the linear
//!   velocity of the body-fixed point at the frame's origin;
//! - a force vector is `[n; f]`: the moment about the frame's origin first, then the force;
//! - a [`Transform`] is the pose of a child frame B in a parent frame A, `x_A = R x_B + p`. Its
//!   motion transform A → B is `X = [[Rᵀ, 0], [−Rᵀ [p]×, Rᵀ]]`, and the force transform B → A is
//!   `Xᵀ` (the dual), so forces travel down the chain with the same data;
//! - a [`SpatialInertia`] is stored as mass `m`, first moment `h = m c` (c the centre of mass) and
//!   the rotational inertia `Ī_O` about the frame's origin, i.e. the 6x6 matrix
//!   `[[Ī_O, [h]×], [[h]×ᵀ, m 1]]`. Inertias of rigidly joined bodies expressed in one frame add.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// The skew-symmetric matrix `[a]×` with `[a]× b = a × b`.
#[inline]
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// `[a]× [b]×ᵀ`: the symmetric matrix that the parallel-axis theorem adds (`[c]× [c]×ᵀ =
/// (c·c) 1 − c cᵀ`); bilinear, so a shifted inertia is a sum of these.
#[inline]
fn cross_cross_t(a: &Vector3<f64>, b: &Vector3<f64>) -> Matrix3<f64> {
    // [a]x [b]x^T = -[a]x [b]x = (a.b) 1 - b a^T
    Matrix3::identity() * a.dot(b) - b * a.transpose()
}

/// The rotation matrix of URDF's `rpy` (fixed axes: roll about x, then pitch about y, then yaw
/// about z, i.e. `R = Rz(yaw) Ry(pitch) Rx(roll)`).
pub fn rotation_from_rpy(rpy: [f64; 3]) -> Matrix3<f64> {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
    let ry = Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
    let rz = Matrix3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
    rz * ry * rx
}

/// A motion vector `[ω; v]` (angular velocity or acceleration, then the linear part at the origin).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motion {
    /// Angular part ω.
    pub ang: Vector3<f64>,
    /// Linear part v (of the body point at the frame's origin).
    pub lin: Vector3<f64>,
}

/// A force vector `[n; f]` (moment about the frame's origin, then force).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Force {
    /// Moment n about the origin.
    pub ang: Vector3<f64>,
    /// Force f.
    pub lin: Vector3<f64>,
}

impl Motion {
    /// The zero motion.
    pub const ZERO: Motion = Motion { ang: Vector3::new(0.0, 0.0, 0.0), lin: Vector3::new(0.0, 0.0, 0.0) };

    /// The spatial cross product for motions, `self ×m m` = `[ω×m_ω; ω×m_v + v×m_ω]`.
    #[inline]
    pub fn cross_motion(&self, m: &Motion) -> Motion {
        Motion { ang: self.ang.cross(&m.ang), lin: self.ang.cross(&m.lin) + self.lin.cross(&m.ang) }
    }
    /// `self ×m [s; 0]` for a pure rotation `s` (a revolute joint's motion `S q'`).
    #[inline]
    pub fn cross_rotation(&self, s: &Vector3<f64>) -> Motion {
        Motion { ang: self.ang.cross(s), lin: self.lin.cross(s) }
    }
    /// The spatial cross product for forces, `self ×f f` = `[ω×n + v×f; ω×f]`.
    #[inline]
    pub fn cross_force(&self, f: &Force) -> Force {
        Force { ang: self.ang.cross(&f.ang) + self.lin.cross(&f.lin), lin: self.ang.cross(&f.lin) }
    }
    /// As a 6-vector `[ω; v]`.
    pub fn to_vector(&self) -> Vector6<f64> {
        Vector6::new(self.ang.x, self.ang.y, self.ang.z, self.lin.x, self.lin.y, self.lin.z)
    }
    /// `self + other`.
    #[inline]
    pub fn add(&self, other: &Motion) -> Motion {
        Motion { ang: self.ang + other.ang, lin: self.lin + other.lin }
    }
}

impl Force {
    /// The zero force.
    pub const ZERO: Force = Force { ang: Vector3::new(0.0, 0.0, 0.0), lin: Vector3::new(0.0, 0.0, 0.0) };

    /// As a 6-vector `[n; f]`.
    pub fn to_vector(&self) -> Vector6<f64> {
        Vector6::new(self.ang.x, self.ang.y, self.ang.z, self.lin.x, self.lin.y, self.lin.z)
    }
    /// The power (scalar product) with a motion, `fᵀ m`.
    #[inline]
    pub fn dot(&self, m: &Motion) -> f64 {
        self.ang.dot(&m.ang) + self.lin.dot(&m.lin)
    }
    /// `self + other`.
    #[inline]
    pub fn add(&self, other: &Force) -> Force {
        Force { ang: self.ang + other.ang, lin: self.lin + other.lin }
    }
}

/// The pose of a child frame B in a parent frame A: `x_A = rot x_B + pos`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// B's axes in A's coordinates (columns), R.
    pub rot: Matrix3<f64>,
    /// B's origin in A's coordinates, p.
    pub pos: Vector3<f64>,
}

impl Default for Transform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Transform {
    /// B = A.
    pub const IDENTITY: Transform =
        Transform { rot: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), pos: Vector3::new(0.0, 0.0, 0.0) };

    /// From URDF's `<origin xyz rpy>`.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        Self { rot: rotation_from_rpy(rpy), pos: Vector3::from(xyz) }
    }

    /// The pose of C in A, where `self` is B in A and `child` is C in B.
    #[inline]
    pub fn compose(&self, child: &Transform) -> Transform {
        Transform { rot: self.rot * child.rot, pos: self.rot * child.pos + self.pos }
    }

    /// A point given in B, in A's coordinates.
    #[inline]
    pub fn apply_point(&self, x_b: &Vector3<f64>) -> Vector3<f64> {
        self.rot * x_b + self.pos
    }

    /// Motion from A's coordinates to B's: `X m` = `[Rᵀ ω; Rᵀ (v − p × ω)]`.
    #[inline]
    pub fn motion_to_child(&self, m: &Motion) -> Motion {
        Motion { ang: self.rot.tr_mul(&m.ang), lin: self.rot.tr_mul(&(m.lin - self.pos.cross(&m.ang))) }
    }

    /// Force from B's coordinates to A's: `Xᵀ f` = `[R n + p × R f; R f]`.
    #[inline]
    pub fn force_to_parent(&self, f: &Force) -> Force {
        let lin = self.rot * f.lin;
        Force { ang: self.rot * f.ang + self.pos.cross(&lin), lin }
    }

    /// An inertia given in B, expressed in A: `Xᵀ I X` (m unchanged, `h_A = R h_B + m p`,
    /// `Ī_A = R Ī_B Rᵀ + [p]×[R h_B]×ᵀ + [R h_B]×[p]×ᵀ + m [p]×[p]×ᵀ`, the parallel-axis theorem
    /// written without dividing by m, so it also holds for a massless body).
    #[inline]
    pub fn inertia_to_parent(&self, i: &SpatialInertia) -> SpatialInertia {
        let rh = self.rot * i.h;
        let p = &self.pos;
        SpatialInertia {
            mass: i.mass,
            h: rh + p * i.mass,
            i_o: self.rot * i.i_o * self.rot.transpose()
                + cross_cross_t(p, &rh)
                + cross_cross_t(&rh, p)
                + cross_cross_t(p, p) * i.mass,
        }
    }

    /// The 6x6 motion transform A → B, `[[Rᵀ, 0], [−Rᵀ [p]×, Rᵀ]]` (for tests and documentation).
    pub fn to_motion_matrix(&self) -> Matrix6<f64> {
        let rt = self.rot.transpose();
        let mut x = Matrix6::zeros();
        x.fixed_view_mut::<3, 3>(0, 0).copy_from(&rt);
        x.fixed_view_mut::<3, 3>(3, 3).copy_from(&rt);
        x.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-rt * skew(&self.pos)));
        x
    }
}

/// The inertia of a rigid body in a frame: mass, first moment and rotational inertia about the
/// frame's origin (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpatialInertia {
    /// m (kg).
    pub mass: f64,
    /// h = m c [kg m], c the centre of mass in this frame.
    pub h: Vector3<f64>,
    /// Ī_O [kg m²], the rotational inertia about this frame's origin.
    pub i_o: Matrix3<f64>,
}

impl Default for SpatialInertia {
    fn default() -> Self {
        Self::ZERO
    }
}

impl SpatialInertia {
    /// No mass.
    pub const ZERO: SpatialInertia = SpatialInertia {
        mass: 0.0,
        h: Vector3::new(0.0, 0.0, 0.0),
        i_o: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// A body of mass `m` with its centre of mass at `com` and rotational inertia `i_com` about
    /// the centre of mass (axes parallel to this frame's): `Ī_O = Ī_c + m [c]×[c]×ᵀ`.
    pub fn from_com(mass: f64, com: Vector3<f64>, i_com: Matrix3<f64>) -> Self {
        SpatialInertia { mass, h: com * mass, i_o: i_com + cross_cross_t(&com, &com) * mass }
    }

    /// The sum of two inertias given in the same frame (two bodies joined rigidly).
    #[inline]
    pub fn add(&self, other: &SpatialInertia) -> SpatialInertia {
        SpatialInertia { mass: self.mass + other.mass, h: self.h + other.h, i_o: self.i_o + other.i_o }
    }

    /// The centre of mass c = h / m (None for a massless body).
    pub fn com(&self) -> Option<Vector3<f64>> {
        (self.mass > 0.0).then(|| self.h / self.mass)
    }

    /// The rotational inertia about the centre of mass, `Ī_O − m [c]×[c]×ᵀ` (None if massless).
    pub fn inertia_about_com(&self) -> Option<Matrix3<f64>> {
        self.com().map(|c| self.i_o - cross_cross_t(&c, &c) * self.mass)
    }

    /// `I m` = `[Ī_O ω + h × v; m v − h × ω]`: the momentum of a body moving with `m`.
    #[inline]
    pub fn mul_motion(&self, m: &Motion) -> Force {
        Force { ang: self.i_o * m.ang + self.h.cross(&m.lin), lin: m.lin * self.mass - self.h.cross(&m.ang) }
    }

    /// `I [s; 0]` for a pure rotation `s`: `[Ī_O s; −h × s]`.
    #[inline]
    pub fn mul_rotation(&self, s: &Vector3<f64>) -> Force {
        Force { ang: self.i_o * s, lin: -self.h.cross(s) }
    }

    /// The 6x6 matrix `[[Ī_O, [h]×], [[h]×ᵀ, m 1]]` (for tests and documentation).
    pub fn to_matrix(&self) -> Matrix6<f64> {
        let mut i = Matrix6::zeros();
        i.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.i_o);
        i.fixed_view_mut::<3, 3>(0, 3).copy_from(&skew(&self.h));
        i.fixed_view_mut::<3, 3>(3, 0).copy_from(&skew(&self.h).transpose());
        i.fixed_view_mut::<3, 3>(3, 3).copy_from(&(Matrix3::identity() * self.mass));
        i
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close6(a: &Vector6<f64>, b: &Vector6<f64>) {
        assert!((a - b).amax() < 1e-12 * (1.0 + b.amax()), "{a} vs {b}");
    }

    fn sample_transform() -> Transform {
        Transform::from_xyz_rpy([0.3, -0.2, 0.5], [0.4, -1.1, 2.0])
    }

    fn sample_inertia() -> SpatialInertia {
        let i_com = Matrix3::new(0.3, 0.01, -0.02, 0.01, 0.2, 0.03, -0.02, 0.03, 0.25);
        SpatialInertia::from_com(2.5, Vector3::new(0.1, -0.05, 0.2), i_com)
    }

    #[test]
    fn rpy_is_fixed_axis_roll_pitch_yaw() {
        // Yaw alone turns x into y; roll alone turns y into z.
        let r = rotation_from_rpy([0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        assert!((r * Vector3::x() - Vector3::y()).norm() < 1e-15);
        let r = rotation_from_rpy([std::f64::consts::FRAC_PI_2, 0.0, 0.0]);
        assert!((r * Vector3::y() - Vector3::z()).norm() < 1e-15);
        // Orthonormal.
        let r = rotation_from_rpy([0.4, -1.1, 2.0]);
        assert!((r.transpose() * r - Matrix3::identity()).amax() < 1e-15);
    }

    #[test]
    fn short_forms_equal_the_6x6_matrices() {
        let t = sample_transform();
        let i = sample_inertia();
        let m = Motion { ang: Vector3::new(0.3, -1.0, 0.7), lin: Vector3::new(-0.2, 0.5, 1.5) };
        let f = Force { ang: Vector3::new(1.0, 2.0, -0.5), lin: Vector3::new(0.1, -0.3, 0.9) };
        let x = t.to_motion_matrix();
        close6(&t.motion_to_child(&m).to_vector(), &(x * m.to_vector()));
        close6(&t.force_to_parent(&f).to_vector(), &(x.transpose() * f.to_vector()));
        close6(&i.mul_motion(&m).to_vector(), &(i.to_matrix() * m.to_vector()));
        let ip = t.inertia_to_parent(&i);
        assert!((ip.to_matrix() - x.transpose() * i.to_matrix() * x).amax() < 1e-12);
        // Cross products against their 6x6 forms crm(v) and crf(v) = -crm(v)^T.
        let mut crm = Matrix6::zeros();
        crm.fixed_view_mut::<3, 3>(0, 0).copy_from(&skew(&m.ang));
        crm.fixed_view_mut::<3, 3>(3, 3).copy_from(&skew(&m.ang));
        crm.fixed_view_mut::<3, 3>(3, 0).copy_from(&skew(&m.lin));
        let m2 = Motion { ang: Vector3::new(-0.4, 0.1, 0.2), lin: Vector3::new(0.3, 0.3, -0.6) };
        close6(&m.cross_motion(&m2).to_vector(), &(crm * m2.to_vector()));
        close6(&m.cross_force(&f).to_vector(), &(-crm.transpose() * f.to_vector()));
        let s = Vector3::new(0.0, 0.6, 0.8);
        close6(
            &m.cross_rotation(&s).to_vector(),
            &m.cross_motion(&Motion { ang: s, lin: Vector3::zeros() }).to_vector(),
        );
        close6(&i.mul_rotation(&s).to_vector(), &i.mul_motion(&Motion { ang: s, lin: Vector3::zeros() }).to_vector());
    }

    #[test]
    fn inertia_round_trips_through_its_centre_of_mass() {
        let i = sample_inertia();
        let c = i.com().unwrap();
        assert!((c - Vector3::new(0.1, -0.05, 0.2)).norm() < 1e-15);
        let i_com = i.inertia_about_com().unwrap();
        assert!((i_com - Matrix3::new(0.3, 0.01, -0.02, 0.01, 0.2, 0.03, -0.02, 0.03, 0.25)).amax() < 1e-15);
        // Moving the body moves its centre of mass and keeps the inertia about it (rotated).
        let t = sample_transform();
        let ip = t.inertia_to_parent(&i);
        assert!((ip.com().unwrap() - t.apply_point(&c)).norm() < 1e-14);
        assert!((ip.inertia_about_com().unwrap() - t.rot * i_com * t.rot.transpose()).amax() < 1e-14);
        assert_eq!(SpatialInertia::ZERO.com(), None);
    }

    #[test]
    fn composed_transforms_compose_their_matrices() {
        let a = sample_transform();
        let b = Transform::from_xyz_rpy([-0.1, 0.7, 0.0], [1.0, 0.2, -0.3]);
        let ab = a.compose(&b);
        // Motion A -> C equals (B -> C)(A -> B).
        assert!((ab.to_motion_matrix() - b.to_motion_matrix() * a.to_motion_matrix()).amax() < 1e-14);
    }
}
