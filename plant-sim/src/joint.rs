//! The flexible joint of the paper, eqs. (1)-(3), integrated with fixed-step RK4.
//!
//! # Model (derivation in docs/PHYSICS.md)
//!
//! State x = [q, q', theta_m, theta_m'] (link angle, link velocity, motor angle, motor velocity;
//! q = 0 is the link hanging down, at rest, with tau = 0).
//!
//! ```text
//! tau      = ks (theta_m/n - q)                                        (3)
//! Jl q''   = tau - m g l sin q - bl q'                                 (1) + link damping bl
//! Jm th''  = tau_m - bm th' - tau/n - rho_m(t)                         (2')
//! ```
//!
//! Eq. (2) as printed subtracts `tau`, not `tau/n`. The joint torque acts on the link side of the
//! gear; the motor feels it divided by the ratio n. Only with `tau/n` does differentiating (3)
//! twice give the paper's eq. (7), `tau'' + a tau + rho = b tau_m` with
//! `a = ks (1/(n^2 Jm) + 1/Jl)`, `b = ks/(n Jm)`, and only then is the energy
//! `1/2 Jl q'^2 + 1/2 Jm th'^2 + 1/2 ks (th/n - q)^2 + m g l (1 - cos q)` conserved when
//! tau_m = bm = bl = rho_m = 0 (a test checks this).
//!
//! The motor torque is held constant over each integration interval (zero-order hold); the
//! disturbance is a function of time and is evaluated inside the RK4 stages.

use flexjoint_common::config::{DisturbanceParams, DisturbancePlacement, JointParams};

/// The joint's physical parameters (Table 1), in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointModel {
    /// ks [Nm/rad].
    pub ks: f64,
    /// m [kg].
    pub m: f64,
    /// n [-].
    pub n: f64,
    /// l [m].
    pub l: f64,
    /// Jl [kg m^2].
    pub jl: f64,
    /// Jm [kg m^2].
    pub jm: f64,
    /// bm [Nm s/rad].
    pub bm: f64,
    /// bl [Nm s/rad].
    pub bl: f64,
    /// g [m/s^2].
    pub g: f64,
}

impl From<&JointParams> for JointModel {
    fn from(p: &JointParams) -> Self {
        Self {
            ks: p.stiffness_nm_per_rad,
            m: p.link_mass_kg,
            n: p.gear_ratio,
            l: p.link_length_m,
            jl: p.link_inertia_kgm2,
            jm: p.motor_inertia_kgm2,
            bm: p.motor_damping_nms_per_rad,
            bl: p.link_damping_nms_per_rad,
            g: p.gravity_m_per_s2,
        }
    }
}

impl JointModel {
    /// Eq. (7): a = ks (1/(n^2 Jm) + 1/Jl) [1/s^2].
    pub fn a(&self) -> f64 {
        self.ks * (1.0 / (self.n * self.n * self.jm) + 1.0 / self.jl)
    }
    /// Eq. (7): b = ks/(n Jm) [1/(kg m^2 s^0)], so that b tau_m has the unit of tau''.
    pub fn b(&self) -> f64 {
        self.ks / (self.n * self.jm)
    }
    /// m g l [Nm]: the gravity torque of the horizontal link.
    pub fn mgl(&self) -> f64 {
        self.m * self.g * self.l
    }
    /// Joint torque of a state, eq. (3).
    #[inline]
    pub fn joint_torque(&self, x: &JointState) -> f64 {
        self.ks * (x.theta_m / self.n - x.q)
    }
    /// Total mechanical energy [J] (kinetic + spring + gravity, zero hanging at rest).
    pub fn energy(&self, x: &JointState) -> f64 {
        let spring = x.theta_m / self.n - x.q;
        0.5 * self.jl * x.q_dot * x.q_dot
            + 0.5 * self.jm * x.theta_m_dot * x.theta_m_dot
            + 0.5 * self.ks * spring * spring
            + self.mgl() * (1.0 - x.q.cos())
    }
    /// The state at rest under a joint torque tau: tau = m g l sin q (needs |tau| <= m g l).
    pub fn static_equilibrium(&self, tau: f64) -> Option<JointState> {
        let s = tau / self.mgl();
        if !(-1.0..=1.0).contains(&s) {
            return None;
        }
        let q = s.asin();
        Some(JointState { q, q_dot: 0.0, theta_m: self.n * (q + tau / self.ks), theta_m_dot: 0.0 })
    }
    /// Motor torque that holds [`Self::static_equilibrium`]: tau_m = tau/n (eq. 2' at rest).
    pub fn holding_motor_torque(&self, tau: f64) -> f64 {
        tau / self.n
    }

    /// State derivative for a held motor torque and a motor-side disturbance torque.
    #[inline]
    fn derivative(&self, x: &JointState, tau_m: f64, rho_m: f64) -> JointState {
        let tau = self.joint_torque(x);
        let q_ddot = (tau - self.mgl() * x.q.sin() - self.bl * x.q_dot) / self.jl;
        let theta_m_ddot = (tau_m - self.bm * x.theta_m_dot - tau / self.n - rho_m) / self.jm;
        JointState { q: x.q_dot, q_dot: q_ddot, theta_m: x.theta_m_dot, theta_m_dot: theta_m_ddot }
    }

    /// The Jacobian of the state derivative x' = f(x, tau_m, rho_m) at the state `x`: the model
    /// linearised there (`flexjoint analyze` takes q = 0, hanging at rest). f is affine in the
    /// inputs, so the result holds for every tau_m and rho_m, and only q (through m g l sin q)
    /// moves it. Checked against central differences of the derivative in the tests.
    pub fn jacobian(&self, x: &JointState) -> Jacobian {
        let (ks, n, jl, jm) = (self.ks, self.n, self.jl, self.jm);
        #[rustfmt::skip]
        let df_dx = [
            [0.0, 1.0, 0.0, 0.0],
            [(-ks - self.mgl() * x.q.cos()) / jl, -self.bl / jl, ks / (n * jl), 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [ks / (n * jm), 0.0, -ks / (n * n * jm), -self.bm / jm],
        ];
        Jacobian { df_dx, df_dtau_m: [0.0, 0.0, 0.0, 1.0 / jm] }
    }

    /// The gradient of the joint torque (eq. 3) over the state, d tau / dx (constant: tau is
    /// linear in x). With [`Self::jacobian`], tau' = (d tau / dx) x'.
    pub fn joint_torque_gradient(&self) -> [f64; 4] {
        [-self.ks, 0.0, self.ks / self.n, 0.0]
    }
}

/// The model linearised at a state: x' ≈ f(x0) + df_dx (x - x0) + df_dtau_m (tau_m - tau_m0).
/// Rows and columns in the order of [`JointState::to_array`]: q, q', theta_m, theta_m'.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jacobian {
    /// ∂f/∂x, row i the derivative of component i of x'.
    pub df_dx: [[f64; 4]; 4],
    /// ∂f/∂tau_m (a motor-side disturbance rho_m enters as its negative).
    pub df_dtau_m: [f64; 4],
}

/// The joint's state.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct JointState {
    /// Link angle q [rad].
    pub q: f64,
    /// Link velocity q' [rad/s].
    pub q_dot: f64,
    /// Motor angle theta_m [rad].
    pub theta_m: f64,
    /// Motor velocity theta_m' [rad/s].
    pub theta_m_dot: f64,
}

impl JointState {
    /// [q, q', theta_m, theta_m'].
    pub fn to_array(&self) -> [f64; 4] {
        [self.q, self.q_dot, self.theta_m, self.theta_m_dot]
    }
    /// The state of [q, q', theta_m, theta_m'].
    pub fn from_array(x: [f64; 4]) -> Self {
        Self { q: x[0], q_dot: x[1], theta_m: x[2], theta_m_dot: x[3] }
    }
    #[inline]
    fn axpy(&self, k: f64, d: &JointState) -> JointState {
        JointState {
            q: self.q + k * d.q,
            q_dot: self.q_dot + k * d.q_dot,
            theta_m: self.theta_m + k * d.theta_m,
            theta_m_dot: self.theta_m_dot + k * d.theta_m_dot,
        }
    }
    /// True if every component is finite.
    pub fn is_finite(&self) -> bool {
        self.q.is_finite() && self.q_dot.is_finite() && self.theta_m.is_finite() && self.theta_m_dot.is_finite()
    }
}

/// The disturbance rho_m(t) = offset + A sin(w t), and where it enters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disturbance {
    /// A (Nm for motor placement, Nm/s^2 for lumped).
    pub amplitude: f64,
    /// w [rad/s].
    pub omega: f64,
    /// Constant part (same unit as A).
    pub offset: f64,
    /// Where it enters.
    pub placement: DisturbancePlacement,
}

impl From<&DisturbanceParams> for Disturbance {
    fn from(p: &DisturbanceParams) -> Self {
        Self { amplitude: p.amplitude, omega: p.frequency_rad_per_s, offset: p.offset, placement: p.placement }
    }
}

impl Disturbance {
    /// No disturbance.
    pub const NONE: Disturbance =
        Disturbance { amplitude: 0.0, omega: 0.0, offset: 0.0, placement: DisturbancePlacement::Motor };

    /// The disturbance's value at time t, in its own unit.
    #[inline]
    pub fn value(&self, t_s: f64) -> f64 {
        self.offset + self.amplitude * (self.omega * t_s).sin()
    }

    /// The equivalent motor-side torque [Nm] at time t: rho_m itself for `motor` placement; for
    /// `lumped`, the d added to rho of eq. (7) equals a motor torque d/b, because rho contains
    /// b rho_m (eq. 7: rho = b (bm theta_m' + rho_m) - ks/Jl m g l sin q).
    #[inline]
    pub fn motor_equivalent_nm(&self, t_s: f64, model: &JointModel) -> f64 {
        match self.placement {
            DisturbancePlacement::Motor => self.value(t_s),
            DisturbancePlacement::Lumped => self.value(t_s) / model.b(),
        }
    }
}

/// The simulated joint: model, disturbance, state and plant time.
#[derive(Debug, Clone)]
pub struct FlexibleJoint {
    model: JointModel,
    disturbance: Disturbance,
    state: JointState,
    t_s: f64,
    h_s: f64,
}

impl FlexibleJoint {
    /// A joint at rest at q = 0 (hanging, tau = 0), plant time 0, RK4 step `h_s`.
    pub fn new(model: JointModel, disturbance: Disturbance, h_s: f64) -> Self {
        Self { model, disturbance, state: JointState::default(), t_s: 0.0, h_s }
    }

    /// Start from another state.
    pub fn with_state(mut self, state: JointState) -> Self {
        self.state = state;
        self
    }

    /// The model.
    pub fn model(&self) -> &JointModel {
        &self.model
    }
    /// The disturbance.
    pub fn disturbance(&self) -> &Disturbance {
        &self.disturbance
    }
    /// Current state.
    pub fn state(&self) -> &JointState {
        &self.state
    }
    /// Plant time since start [s].
    pub fn time_s(&self) -> f64 {
        self.t_s
    }
    /// True joint torque now [Nm].
    pub fn joint_torque(&self) -> f64 {
        self.model.joint_torque(&self.state)
    }
    /// Motor-side equivalent of the disturbance now [Nm].
    pub fn disturbance_equiv_nm(&self) -> f64 {
        self.disturbance.motor_equivalent_nm(self.t_s, &self.model)
    }

    /// The RK4 step h [s].
    pub fn step_s(&self) -> f64 {
        self.h_s
    }

    /// Advance by `dt_s` with the motor torque `tau_m` held: whole RK4 steps of h, then one
    /// shorter step for the remainder (real-time mode switches commands at arbitrary instants).
    /// Allocation-free.
    pub fn advance(&mut self, tau_m: f64, dt_s: f64) {
        let mut left = dt_s;
        // A remainder below 1e-9 h is rounding of dt/h, not time to integrate.
        let eps = 1e-9 * self.h_s;
        while left > eps {
            let h = if left >= self.h_s - eps { self.h_s } else { left };
            self.rk4(tau_m, h);
            left -= h;
        }
    }

    #[inline]
    fn rk4(&mut self, tau_m: f64, h: f64) {
        let (m, d, x, t) = (&self.model, &self.disturbance, self.state, self.t_s);
        // The disturbance at the step's three distinct stage times (k2 and k3 share t + h/2):
        // one `sin` fewer per step than evaluating it per stage.
        let (d0, d_mid, d1) =
            (d.motor_equivalent_nm(t, m), d.motor_equivalent_nm(t + 0.5 * h, m), d.motor_equivalent_nm(t + h, m));
        let f = |x: &JointState, rho: f64| m.derivative(x, tau_m, rho);
        let k1 = f(&x, d0);
        let k2 = f(&x.axpy(0.5 * h, &k1), d_mid);
        let k3 = f(&x.axpy(0.5 * h, &k2), d_mid);
        let k4 = f(&x.axpy(h, &k3), d1);
        let w = h / 6.0;
        self.state = JointState {
            q: x.q + w * (k1.q + 2.0 * k2.q + 2.0 * k3.q + k4.q),
            q_dot: x.q_dot + w * (k1.q_dot + 2.0 * k2.q_dot + 2.0 * k3.q_dot + k4.q_dot),
            theta_m: x.theta_m + w * (k1.theta_m + 2.0 * k2.theta_m + 2.0 * k3.theta_m + k4.theta_m),
            theta_m_dot: x.theta_m_dot
                + w * (k1.theta_m_dot + 2.0 * k2.theta_m_dot + 2.0 * k3.theta_m_dot + k4.theta_m_dot),
        };
        self.t_s = t + h;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn table1() -> JointModel {
        JointModel::from(&JointParams::default())
    }

    fn undamped() -> JointModel {
        JointModel { bm: 0.0, bl: 0.0, ..table1() }
    }

    #[test]
    fn coefficients_of_eq_7() {
        let m = table1();
        // Hand-computed from Table 1: a = 114000 (1/(300^2 0.004) + 1/0.2219), b = 114000/(300 0.004).
        assert!((m.a() - 114_000.0 * (1.0 / 360.0 + 1.0 / 0.2219)).abs() < 1e-6);
        assert!((m.b() - 95_000.0).abs() < 1e-9);
    }

    #[test]
    fn static_equilibrium_holds_tau_equal_mgl_sin_q() {
        // At rest under the holding torque, nothing moves: tau = m g l sin q.
        let m = table1();
        for tau in [0.0, 2.0, -5.0, 15.0] {
            let x0 = m.static_equilibrium(tau).unwrap();
            assert!((m.joint_torque(&x0) - tau).abs() < 1e-9);
            assert!((tau - m.mgl() * x0.q.sin()).abs() < 1e-9);
            let mut j = FlexibleJoint::new(m, Disturbance::NONE, 1e-5).with_state(x0);
            j.advance(m.holding_motor_torque(tau), 1.0);
            let x = j.state();
            assert!((x.q - x0.q).abs() < 1e-9, "tau {tau}: q drifted {} -> {}", x0.q, x.q);
            assert!(x.q_dot.abs() < 1e-8 && x.theta_m_dot.abs() < 1e-6);
            assert!((j.joint_torque() - tau).abs() < 1e-6);
        }
        assert!(m.static_equilibrium(2.0 * m.mgl()).is_none());
    }

    #[test]
    fn energy_is_conserved_without_damping_or_input() {
        // Only with tau/n in eq. (2') is this energy conserved: with eq. (2) as printed the spring
        // does net work and E changes at first order.
        let m = undamped();
        let x0 = JointState { q: 0.4, q_dot: -1.0, theta_m: 300.0 * 0.4 + 0.01, theta_m_dot: 50.0 };
        let e0 = m.energy(&x0);
        let mut j = FlexibleJoint::new(m, Disturbance::NONE, 1e-5).with_state(x0);
        for _ in 0..20 {
            j.advance(0.0, 0.1);
            let rel = (m.energy(j.state()) - e0).abs() / e0;
            assert!(rel < 1e-8, "energy drifted by {rel:e} at t = {}", j.time_s());
        }
    }

    #[test]
    fn energy_changes_by_the_work_of_the_motor_torque() {
        // dE/dt = tau_m theta_m' with bm = bl = 0: integrate the power alongside (trapezoid on a
        // fine grid) and compare.
        let m = undamped();
        let mut j = FlexibleJoint::new(m, Disturbance::NONE, 1e-5);
        let tau_m = 0.01;
        let (mut work, dt) = (0.0, 1e-4);
        let mut p_prev = tau_m * j.state().theta_m_dot;
        for _ in 0..10_000 {
            j.advance(tau_m, dt);
            let p = tau_m * j.state().theta_m_dot;
            work += 0.5 * (p + p_prev) * dt;
            p_prev = p;
        }
        let e = m.energy(j.state());
        assert!((e - work).abs() < 1e-6 * work.abs().max(1e-3), "E {e} vs work {work}");
    }

    /// Dominant frequency of a signal by counting zero crossings of its deviation from the mean.
    fn crossing_frequency_hz(x: &[f64], dt: f64) -> f64 {
        let mean = x.iter().sum::<f64>() / x.len() as f64;
        let crossings: Vec<usize> = (1..x.len()).filter(|&i| (x[i - 1] - mean) * (x[i] - mean) < 0.0).collect();
        let span = (crossings[crossings.len() - 1] - crossings[0]) as f64 * dt;
        (crossings.len() - 1) as f64 / (2.0 * span)
    }

    #[test]
    fn small_signal_torque_resonance_is_sqrt_a() {
        // Link clamped by a huge inertia would be another model; instead excite the fast mode only:
        // start from rest with a tiny spring deflection. The fast mode of the linearised 4-state
        // model has omega^2 = a + m g l / Jl * (small correction); with gravity off it is exactly a.
        let m = JointModel { g: 0.0, ..undamped() };
        let x0 = JointState { theta_m: 1e-6 * 300.0, ..Default::default() };
        let mut j = FlexibleJoint::new(m, Disturbance::NONE, 1e-6).with_state(x0);
        let dt = 1e-5;
        let tau: Vec<f64> = (0..20_000)
            .map(|_| {
                j.advance(0.0, dt);
                j.joint_torque()
            })
            .collect();
        let f = crossing_frequency_hz(&tau, dt);
        let expected = m.a().sqrt() / (2.0 * PI);
        assert!((f - expected).abs() / expected < 2e-3, "resonance {f} Hz vs sqrt(a)/2pi = {expected} Hz");
    }

    #[test]
    fn slow_mode_of_the_free_joint_is_the_geared_pendulum() {
        // With tau_m = 0 the linearised joint has a slow mode at w^2 = m g l / (Jl + n^2 Jm) to
        // first order in m g l / ks (the reflected rotor inertia n^2 Jm = 360 kg m^2 dominates).
        // The pendulum of the torque-controlled link, sqrt(m g l / Jl) = 1.42 Hz, needs the
        // controller and is tested in the controller's closed-loop tests.
        let m = undamped();
        let x0 = JointState { q: 0.01, theta_m: 300.0 * 0.01, ..Default::default() };
        let mut j = FlexibleJoint::new(m, Disturbance::NONE, 1e-4).with_state(x0);
        let dt = 0.01;
        let q: Vec<f64> = (0..12_000)
            .map(|_| {
                j.advance(0.0, dt);
                j.state().q
            })
            .collect();
        let f = crossing_frequency_hz(&q, dt);
        let expected = (m.mgl() / (m.jl + m.n * m.n * m.jm)).sqrt() / (2.0 * PI);
        assert!((f - expected).abs() / expected < 1e-2, "slow mode {f} Hz vs {expected} Hz");
    }

    #[test]
    fn disturbance_placements_are_equivalent_up_to_b() {
        let m = table1();
        let motor =
            Disturbance { amplitude: 40.0, omega: 20.0 * PI, offset: 0.0, placement: DisturbancePlacement::Motor };
        let lumped = Disturbance { amplitude: 40.0 * m.b(), placement: DisturbancePlacement::Lumped, ..motor };
        let mut a = FlexibleJoint::new(m, motor, 1e-5);
        let mut b = FlexibleJoint::new(m, lumped, 1e-5);
        a.advance(0.0, 0.3);
        b.advance(0.0, 0.3);
        assert!((a.joint_torque() - b.joint_torque()).abs() < 1e-9 * a.joint_torque().abs().max(1.0));
    }

    #[test]
    fn jacobian_matches_central_differences_of_the_derivative() {
        // Damped, so the damping entries are checked too; random states over the whole circle.
        let m = JointModel { bl: 0.3, bm: 0.02, ..table1() };
        let mut seed = 0x9e37_79b9_7f4a_7c15_u64;
        let mut uniform = |lo: f64, hi: f64| {
            // splitmix64
            seed = seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = seed;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^= z >> 31;
            lo + (hi - lo) * (z >> 11) as f64 / (1u64 << 53) as f64
        };
        let eps = f64::EPSILON;
        for _ in 0..50 {
            let q = uniform(-PI, PI);
            let x = JointState {
                q,
                q_dot: uniform(-10.0, 10.0),
                theta_m: m.n * (q + uniform(-0.05, 0.05)),
                theta_m_dot: uniform(-1000.0, 1000.0),
            };
            let (tau_m, rho_m) = (uniform(-50.0, 50.0), uniform(-40.0, 40.0));
            let jac = m.jacobian(&x);
            // Bound on the magnitude of the terms summed in each component of f (its rounding
            // error is a few eps times this).
            let spring = m.ks * (x.theta_m.abs() / m.n + x.q.abs());
            let terms = [
                x.q_dot.abs(),
                (spring + m.mgl() + m.bl * x.q_dot.abs()) / m.jl,
                x.theta_m_dot.abs(),
                (tau_m.abs() + m.bm * x.theta_m_dot.abs() + spring / m.n + rho_m.abs()) / m.jm,
            ];
            let x0 = x.to_array();
            for j in 0..4 {
                let h = 1e-5 * x0[j].abs().max(1.0);
                let (mut plus, mut minus) = (x0, x0);
                plus[j] += h;
                minus[j] -= h;
                // The steps as represented (x + h rounds), exact by Sterbenz.
                let step = (plus[j] - x0[j]) + (x0[j] - minus[j]);
                let fp = m.derivative(&JointState::from_array(plus), tau_m, rho_m).to_array();
                let fm = m.derivative(&JointState::from_array(minus), tau_m, rho_m).to_array();
                for i in 0..4 {
                    let fd = (fp[i] - fm[i]) / step;
                    // Truncation h^2/6 |d^3 f/dx^3| (only m g l sin q / Jl is curved, in q) plus
                    // rounding: 8 eps |terms| per evaluation, over the step.
                    let curvature = if (i, j) == (1, 0) { m.mgl() / m.jl } else { 0.0 };
                    let tol = h * h / 6.0 * curvature + 8.0 * eps * terms[i] / h;
                    let exact = jac.df_dx[i][j];
                    assert!(
                        (fd - exact).abs() <= tol,
                        "df{i}/dx{j} at {x:?}: {exact} vs central difference {fd} (tolerance {tol:e})"
                    );
                }
                if j == 0 {
                    // Tight enough to see the gravity term (m g l cos q / Jl) in the q column.
                    let tol = h * h / 6.0 * m.mgl() / m.jl + 8.0 * eps * terms[1] / h;
                    assert!(tol < 1e-3 * m.mgl() / m.jl, "tolerance {tol:e} would hide gravity");
                }
            }
            // The input: f is affine in tau_m, so a difference of any size is exact up to rounding.
            let h = 1.0;
            let fp = m.derivative(&x, tau_m + h, rho_m).to_array();
            let fm = m.derivative(&x, tau_m - h, rho_m).to_array();
            for i in 0..4 {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                let tol = 8.0 * eps * (terms[i] + h / m.jm) / h;
                assert!((fd - jac.df_dtau_m[i]).abs() <= tol, "df{i}/dtau_m: {} vs {fd}", jac.df_dtau_m[i]);
            }
            // tau' = (d tau / dx) x'.
            let g = m.joint_torque_gradient();
            let tau_rate = (0..4).map(|i| g[i] * m.derivative(&x, tau_m, rho_m).to_array()[i]).sum::<f64>();
            let expected = m.ks * (x.theta_m_dot / m.n - x.q_dot);
            assert!((tau_rate - expected).abs() <= 8.0 * eps * m.ks * (x.theta_m_dot.abs() / m.n + x.q_dot.abs()));
        }
        // Linearised at a state, not only at q = 0: the gravity entry follows cos q.
        let up = m.jacobian(&JointState { q: PI, ..Default::default() });
        assert!((up.df_dx[1][0] - (m.mgl() - m.ks) / m.jl).abs() < 1e-9 * m.ks / m.jl);
    }

    #[test]
    fn partial_steps_integrate_to_the_same_time() {
        let mut j = FlexibleJoint::new(table1(), Disturbance::NONE, 1e-5);
        j.advance(0.01, 0.000_333_3);
        j.advance(0.01, 0.000_666_7);
        assert!((j.time_s() - 0.001).abs() < 1e-15);
    }
}
