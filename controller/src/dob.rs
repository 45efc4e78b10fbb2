//! The disturbance observer of Figs. 2 and 4, as one discrete 3-state filter.
//!
//! ```text
//! d_hat = Q/Pn · tau  -  Q · tau_m          Pn = b / (s^2 + an)      (eq. 8)
//! tau_m = u - d_hat                          Q  = Q31 of eq. (10)
//! ```
//!
//! 1/Pn alone is improper (s^2); Q/Pn = (3 fc s + 1)(s^2 + an) / (b (fc s + 1)^3) is biproper, so
//! both paths share the denominator (fc s + 1)^3 and form one 3-state, 2-input, 1-output system in
//! observer canonical form. Its states are scaled by diag(1, fc, fc^2) so every matrix entry is of
//! order 1/fc (the raw companion form has entries up to 1/fc^3 = 1e6, which costs accuracy in the
//! matrix exponential).
//!
//! Discretisation at construction (never in the loop):
//! - ZOH (default): `[Ad Bd; 0 I] = exp([A B; 0 0] T)` with nalgebra's matrix exponential.
//!   Q is strictly proper, so the tau_m path has no direct feedthrough and `tau_m = u - d_hat` is
//!   explicit (no algebraic loop). The tau path keeps its feedthrough 3/(b fc^2).
//! - Tustin: bilinear with the sqrt(T) split; the tau_m path then has a feedthrough Dm and the loop
//!   is solved exactly: `tau_m = (u - C x - D_tau tau) / (1 + Dm)`.

use flexjoint_common::config::{Discretisation, JointParams};
use nalgebra::{Matrix3, SMatrix, Vector3};
use num_complex::Complex64;

/// The nominal plant of eq. (8), Pn(s) = b / (s^2 + an), with the nominal link inertia Jln.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalPlant {
    /// an = ks (1/(n^2 Jm) + 1/Jln) [1/s^2].
    pub an: f64,
    /// b = ks / (n Jm).
    pub b: f64,
}

impl NominalPlant {
    /// From the joint's parameters, with `jln` in place of Jl.
    pub fn new(joint: &JointParams, jln: f64) -> Self {
        let (ks, n, jm) = (joint.stiffness_nm_per_rad, joint.gear_ratio, joint.motor_inertia_kgm2);
        Self { an: ks * (1.0 / (n * n * jm) + 1.0 / jln), b: ks / (n * jm) }
    }
    /// Pn(j w).
    pub fn response(&self, omega: f64) -> Complex64 {
        Complex64::new(self.b / (self.an - omega * omega), 0.0)
    }
    /// DC gain b / an [Nm joint torque per Nm motor torque].
    pub fn dc_gain(&self) -> f64 {
        self.b / self.an
    }
}

/// The DOB: d_hat = Q/Pn tau - Q tau_m, discretised.
#[derive(Debug, Clone)]
pub struct DisturbanceObserver {
    ad: Matrix3<f64>,
    bd: SMatrix<f64, 3, 2>, // columns: tau, tau_m
    cd: nalgebra::RowVector3<f64>,
    d_tau: f64,
    d_tau_m: f64,
    /// (I - Ad)^-1 Bd: the state after constant inputs forever, per unit input (computed once at
    /// construction, so a restart inside the real-time loop inverts nothing).
    steady_gain: SMatrix<f64, 3, 2>,
    x: Vector3<f64>,
}

/// The discrete DOB's matrices (see [`DisturbanceObserver::matrices`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DobMatrices {
    /// State transition.
    pub ad: Matrix3<f64>,
    /// Input matrix, columns tau and tau_m.
    pub bd: SMatrix<f64, 3, 2>,
    /// Output row.
    pub cd: nalgebra::RowVector3<f64>,
    /// Feedthrough from tau.
    pub d_tau: f64,
    /// Feedthrough from tau_m (0 under ZOH).
    pub d_tau_m: f64,
}

/// The DOB's output for one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DobOutput {
    /// The motor torque to command, tau_m = u - d_hat, after clamping to the limit [Nm].
    pub tau_m: f64,
    /// The disturbance estimate d_hat [Nm].
    pub d_hat: f64,
    /// Whether the clamp acted.
    pub saturated: bool,
}

impl DisturbanceObserver {
    /// Build and discretise for period `t_s`.
    pub fn new(plant: NominalPlant, fc_s: f64, t_s: f64, method: Discretisation) -> Self {
        let (a, b, c, d_tau) = continuous(plant, fc_s);
        let (ad, bd, cd, d_tau, d_tau_m) = match method {
            Discretisation::Zoh => {
                let mut m = SMatrix::<f64, 5, 5>::zeros();
                m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(a * t_s));
                m.fixed_view_mut::<3, 2>(0, 3).copy_from(&(b * t_s));
                let e = m.exp();
                (e.fixed_view::<3, 3>(0, 0).into_owned(), e.fixed_view::<3, 2>(0, 3).into_owned(), c, d_tau, 0.0)
            }
            Discretisation::Tustin => {
                let i = Matrix3::identity();
                let inv = (i - a * (t_s / 2.0)).try_inverse().expect("I - A T/2 is invertible (poles at -1/fc)");
                let ad = inv * (i + a * (t_s / 2.0));
                let bd = inv * b * t_s.sqrt();
                let cd = c * inv * t_s.sqrt();
                let dd = c * inv * b * (t_s / 2.0);
                (ad, bd, cd, d_tau + dd[(0, 0)], dd[(0, 1)])
            }
        };
        // Ad's eigenvalues are exp(-T/fc) (ZOH) or the Tustin image of -1/fc: never 1.
        let steady_gain = (Matrix3::identity() - ad).try_inverse().expect("no discrete pole at z = 1") * bd;
        Self { ad, bd, cd, d_tau, d_tau_m, steady_gain, x: Vector3::zeros() }
    }

    /// One cycle: given the PD(+FF) output `u` and the measured joint torque `tau`, compute the
    /// command tau_m = u - d_hat, clamped to ±`limit_nm`, and update the filter with the tau_m
    /// actually commanded. Allocation-free.
    #[inline]
    pub fn step(&mut self, u: f64, tau: f64, limit_nm: f64) -> DobOutput {
        let known = (self.cd * self.x)[(0, 0)] + self.d_tau * tau; // d_hat without the tau_m part
        let unclamped = (u - known) / (1.0 + self.d_tau_m);
        let tau_m = unclamped.clamp(-limit_nm, limit_nm);
        let d_hat = known + self.d_tau_m * tau_m;
        self.x = self.ad * self.x + self.bd.column(0) * tau + self.bd.column(1) * tau_m;
        DobOutput { tau_m, d_hat, saturated: tau_m != unclamped }
    }

    /// Forget the past: the state the filter would have after constant inputs `tau` and `tau_m`
    /// forever (so a (re)start is bumpless: d_hat starts at its steady value, not at a jump).
    /// Allocation-free and branch-free: called inside the real-time loop after a stale sensor.
    #[inline]
    pub fn reset_to_steady_state(&mut self, tau: f64, tau_m: f64) {
        // The discrete fixed point x = Ad x + Bd u (valid for either discretisation).
        self.x = self.steady_gain * nalgebra::Vector2::new(tau, tau_m);
    }

    /// The discrete filter's frequency response at w: (tau -> d_hat, tau_m -> d_hat).
    pub fn discrete_response(&self, omega: f64, t_s: f64) -> (Complex64, Complex64) {
        let z = Complex64::from_polar(1.0, omega * t_s);
        let m = self.ad.map(|v| Complex64::new(-v, 0.0)) + Matrix3::identity().map(|v| Complex64::new(v, 0.0)) * z;
        let inv = m.try_inverse().expect("z is not a pole");
        let c = self.cd.map(|v| Complex64::new(v, 0.0));
        let b = self.bd.map(|v| Complex64::new(v, 0.0));
        let g = c * inv * b;
        (g[(0, 0)] + self.d_tau, g[(0, 1)] + self.d_tau_m)
    }

    /// The discrete realisation, for loop analysis: x+ = Ad x + Bd [tau, tau_m],
    /// d_hat = Cd x + D_tau tau + D_tau_m tau_m.
    pub fn matrices(&self) -> DobMatrices {
        DobMatrices { ad: self.ad, bd: self.bd, cd: self.cd, d_tau: self.d_tau, d_tau_m: self.d_tau_m }
    }

    /// Direct feedthrough from tau_m (0 under ZOH: no algebraic loop).
    pub fn tau_m_feedthrough(&self) -> f64 {
        self.d_tau_m
    }
}

/// Continuous observer-canonical realisation, states scaled by diag(1, fc, fc^2).
/// Returns (A, B, C, D_tau); D_tau_m = 0.
fn continuous(p: NominalPlant, fc: f64) -> (Matrix3<f64>, SMatrix<f64, 3, 2>, nalgebra::RowVector3<f64>, f64) {
    // Monic denominator (fc s + 1)^3 / fc^3 = s^3 + al2 s^2 + al1 s + al0.
    let (al2, al1, al0) = (3.0 / fc, 3.0 / (fc * fc), 1.0 / (fc * fc * fc));
    let fc3 = fc * fc * fc;
    // Q/Pn numerator / fc^3: (3 fc s^3 + s^2 + 3 fc an s + an) / (b fc^3).
    let (t3, t2, t1, t0) =
        (3.0 * fc / (p.b * fc3), 1.0 / (p.b * fc3), 3.0 * fc * p.an / (p.b * fc3), p.an / (p.b * fc3));
    // -Q numerator / fc^3: -(3 fc s + 1) / fc^3.
    let (m1, m0) = (-3.0 * fc / fc3, -1.0 / fc3);
    // Observer canonical form: x1' = -al2 x1 + x2 + g2 u, x2' = -al1 x1 + x3 + g1 u, x3' = -al0 x1 + g0 u,
    // y = x1 + D u, with g_i = beta_i - D alpha_i.
    let a_raw = Matrix3::new(-al2, 1.0, 0.0, -al1, 0.0, 1.0, -al0, 0.0, 0.0);
    let b_raw = SMatrix::<f64, 3, 2>::new(t2 - t3 * al2, 0.0, t1 - t3 * al1, m1, t0 - t3 * al0, m0);
    // Scale: x~ = S x with S = diag(1, fc, fc^2): A~ = S A S^-1, B~ = S B, C~ = C S^-1 = C.
    let s = Vector3::new(1.0, fc, fc * fc);
    let a = Matrix3::from_fn(|i, j| a_raw[(i, j)] * s[i] / s[j]);
    let b = SMatrix::<f64, 3, 2>::from_fn(|i, j| b_raw[(i, j)] * s[i]);
    (a, b, nalgebra::RowVector3::new(1.0, 0.0, 0.0), t3)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qfilter::QFilter;
    use std::f64::consts::PI;

    const T: f64 = 1e-3;
    const FC: f64 = 0.01;

    fn plant() -> NominalPlant {
        NominalPlant::new(&JointParams::default(), 0.2)
    }

    #[test]
    fn nominal_coefficients() {
        let p = plant();
        assert!((p.an - 114_000.0 * (1.0 / 360.0 + 5.0)).abs() < 1e-6);
        assert!((p.b - 95_000.0).abs() < 1e-9);
    }

    #[test]
    fn continuous_realisation_is_q_over_pn_and_minus_q() {
        let p = plant();
        let (a, b, c, d) = continuous(p, FC);
        for w in [1.0, 30.0, 62.8, 200.0, 1000.0] {
            let s = Complex64::new(0.0, w);
            let m = Matrix3::identity().map(|v| Complex64::new(v, 0.0)) * s - a.map(|v| Complex64::new(v, 0.0));
            let g = c.map(|v| Complex64::new(v, 0.0)) * m.try_inverse().unwrap() * b.map(|v| Complex64::new(v, 0.0));
            let q = QFilter::q31(FC).response(w);
            let want_tau = q / p.response(w);
            let want_tm = -q;
            assert!((g[(0, 0)] + d - want_tau).norm() < 1e-9 * want_tau.norm(), "w {w}");
            assert!((g[(0, 1)] - want_tm).norm() < 1e-9 * want_tm.norm().max(1e-9), "w {w}");
        }
    }

    #[test]
    fn zoh_has_no_algebraic_loop_and_unit_dc_gain() {
        let dob = DisturbanceObserver::new(plant(), FC, T, Discretisation::Zoh);
        assert_eq!(dob.tau_m_feedthrough(), 0.0);
        let (g_tau, g_tm) = dob.discrete_response(0.0, T);
        assert!((g_tm + 1.0).norm() < 1e-9, "{g_tm}");
        assert!((g_tau - 1.0 / plant().dc_gain()).norm() < 1e-6 * (1.0 / plant().dc_gain()), "{g_tau}");
    }

    #[test]
    fn discrete_response_matches_continuous_well_below_nyquist() {
        // The tau_m path (a held input, so ZOH is exact at the samples) matches |Q| within 1 % up
        // to 26 Hz and 2 % at 50 Hz (a tenth of Nyquist; Tustin's frequency warping). The tau path's input is sampled, not held, so ZOH only
        // approximates Q/Pn there: within 1 % up to 10 Hz and 4 % at 50 Hz.
        for method in [Discretisation::Zoh, Discretisation::Tustin] {
            let dob = DisturbanceObserver::new(plant(), FC, T, method);
            for f in [0.5, 2.0, 10.0, 26.0, 50.0] {
                let w = 2.0 * PI * f;
                let (g_tau, g_tm) = dob.discrete_response(w, T);
                let q = QFilter::q31(FC).response(w);
                let rel_tm = (g_tm.norm() - q.norm()).abs() / q.norm();
                let want_tau = (q / plant().response(w)).norm();
                let rel_tau = (g_tau.norm() - want_tau).abs() / want_tau;
                let tol_tm = if f <= 26.0 { 0.01 } else { 0.02 }; // Tustin warps 1.4 % at 50 Hz
                assert!(rel_tm < tol_tm, "{method:?} {f} Hz: |Qd| {} vs |Q| {}", g_tm.norm(), q.norm());
                let tol_tau = if f <= 10.0 { 0.01 } else { 0.04 };
                assert!(rel_tau < tol_tau, "{method:?} {f} Hz: |Q/Pn|d {} vs {want_tau}", g_tau.norm());
            }
        }
    }

    #[test]
    fn steady_state_reset_gives_the_dc_estimate() {
        // With constant inputs the estimate is d_hat = tau / Pn(0) - tau_m = an/b tau - tau_m.
        for method in [Discretisation::Zoh, Discretisation::Tustin] {
            let mut dob = DisturbanceObserver::new(plant(), FC, T, method);
            let (tau, tau_m) = (2.0, 0.3);
            dob.reset_to_steady_state(tau, tau_m);
            // Drive with u such that tau_m stays 0.3: u = tau_m + d_hat.
            let expected = plant().an / plant().b * tau - tau_m;
            let out = dob.step(tau_m + expected, tau, 1e9);
            assert!((out.d_hat - expected).abs() < 1e-6 * expected.abs(), "{method:?}: {} vs {expected}", out.d_hat);
            assert!((out.tau_m - tau_m).abs() < 1e-6);
        }
    }

    #[test]
    fn clamp_limits_tau_m_and_flags_it() {
        let mut dob = DisturbanceObserver::new(plant(), FC, T, Discretisation::Zoh);
        let out = dob.step(500.0, 0.0, 100.0);
        assert!(out.saturated && out.tau_m == 100.0);
    }
}
