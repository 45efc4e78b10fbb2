//! The torque controller of Fig. 4: reference, PD (eq. 11), optional DOB and feedforward.
//!
//! ```text
//! e     = tau_d - tau
//! u     = Kp e + Kd (tau_d' - tau')                          (11)
//!       [+ (an tau_d + tau_d'') / b]                         (pd+dob+ff only)
//! tau_m = u - d_hat                                          (Fig. 4; d_hat = 0 in pd mode)
//! ```
//!
//! tau' comes from the encoders, `ks (theta_m'/n - q')` (eq. 3 differentiated: no lag), or from a
//! low-pass filtered backward difference of tau. A naive backward difference alone costs about
//! 25 deg of phase margin at 1 kHz with the default gains (docs/PHYSICS.md).
//!
//! Faults: a non-finite or implausible input is not used. The controller holds its last safe
//! output, does not advance its filters, and flags the cycle (`INPUT_REJECTED`).

use crate::dob::{DisturbanceObserver, NominalPlant};
use flexjoint_common::config::{Config, ControlMode, Reference, ScenarioParams, TorqueRateSource};
use flexjoint_common::samples::command_flags;
use std::f64::consts::TAU;

/// The desired joint torque and its derivatives at a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorqueReference {
    kind: Reference,
    step_nm: f64,
    amplitude_nm: f64,
    omega: f64,
}

/// tau_d, tau_d', tau_d'' at one instant.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Desired {
    /// tau_d [Nm].
    pub tau: f64,
    /// tau_d' [Nm/s].
    pub rate: f64,
    /// tau_d'' [Nm/s^2].
    pub accel: f64,
}

impl TorqueReference {
    /// From the scenario.
    pub fn new(s: &ScenarioParams) -> Self {
        Self {
            kind: s.reference,
            step_nm: s.step_nm,
            amplitude_nm: s.tracking_amplitude_nm,
            omega: s.tracking_frequency_rad_per_s,
        }
    }

    /// The reference at scenario time t [s] (t = 0 at the first control sample).
    /// Step: tau_d = step from the first sample on, with tau_d' = 0 (no derivative kick).
    /// Tracking: eq. (12), tau_d = A sin(w t), with the analytic derivatives.
    #[inline]
    pub fn at(&self, t_s: f64) -> Desired {
        match self.kind {
            Reference::Step => Desired { tau: self.step_nm, rate: 0.0, accel: 0.0 },
            Reference::Tracking => {
                let (s, c) = (self.omega * t_s).sin_cos();
                Desired {
                    tau: self.amplitude_nm * s,
                    rate: self.amplitude_nm * self.omega * c,
                    accel: -self.amplitude_nm * self.omega * self.omega * s,
                }
            }
        }
    }
}

/// What the controller reads from one sensor sample.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ControlInput {
    /// Scenario time of the sample [s].
    pub t_s: f64,
    /// Measured joint torque [Nm].
    pub tau_nm: f64,
    /// Motor velocity theta_m' [rad/s].
    pub motor_velocity_rad_s: f64,
    /// Link velocity q' [rad/s].
    pub link_velocity_rad_s: f64,
}

/// Everything one cycle computed (logged as the controller state).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ControlOutput {
    /// tau_d [Nm].
    pub tau_d: f64,
    /// tau_d' [Nm/s].
    pub tau_d_rate: f64,
    /// tau as used [Nm].
    pub tau: f64,
    /// tau' as used [Nm/s].
    pub tau_rate: f64,
    /// e = tau_d - tau [Nm].
    pub e: f64,
    /// PD (+FF) output u [Nm].
    pub u: f64,
    /// d_hat [Nm] (0 in pd mode).
    pub d_hat: f64,
    /// The command tau_m [Nm].
    pub tau_m: f64,
    /// [`command_flags`] bits.
    pub flags: u64,
}

/// PD + DOB torque controller. Build once, then call [`TorqueController::step`] once per period;
/// `step` does not allocate.
#[derive(Debug, Clone)]
pub struct TorqueController {
    mode: ControlMode,
    kp: f64,
    kd: f64,
    ks: f64,
    n: f64,
    period_s: f64,
    limit_nm: f64,
    rate_source: TorqueRateSource,
    rate_filter_alpha: f64,
    nominal: NominalPlant,
    reference: TorqueReference,
    dob: DisturbanceObserver,
    prev_tau: Option<f64>,
    rate_filtered: f64,
    last: ControlOutput,
}

impl TorqueController {
    /// Build from the stack's config (gains, mode, DOB, reference), discretising the DOB.
    pub fn new(cfg: &Config) -> Self {
        let c = &cfg.controller;
        let period_s = cfg.timing.period_s;
        let nominal = NominalPlant::new(&cfg.joint, c.nominal_link_inertia_kgm2);
        Self {
            mode: c.mode,
            kp: c.kp,
            kd: c.kd_s,
            ks: cfg.joint.stiffness_nm_per_rad,
            n: cfg.joint.gear_ratio,
            period_s,
            limit_nm: c.motor_torque_limit_nm,
            rate_source: c.torque_rate_source,
            rate_filter_alpha: (-TAU * c.torque_rate_filter_hz * period_s).exp(),
            nominal,
            reference: TorqueReference::new(&cfg.scenario),
            dob: DisturbanceObserver::new(nominal, c.q_filter_time_constant_s, period_s, c.discretisation),
            prev_tau: None,
            rate_filtered: 0.0,
            last: ControlOutput::default(),
        }
    }

    /// The control mode.
    pub fn mode(&self) -> ControlMode {
        self.mode
    }

    /// The nominal plant the DOB and the feedforward use.
    pub fn nominal(&self) -> NominalPlant {
        self.nominal
    }

    /// The last output (what a caller holds when it cannot run a cycle).
    pub fn last_output(&self) -> &ControlOutput {
        &self.last
    }

    /// Bumpless (re)start: set the DOB as if tau and a zero command had been constant, and forget
    /// the torque-rate history.
    pub fn reset(&mut self, tau_nm: f64) {
        self.reset_holding(tau_nm, 0.0);
    }

    /// [`Self::reset`] with the DOB set as if `tau_nm` and the command `tau_m_nm` had been
    /// constant (an arm joint held in a pose by its motor: `tau_m = tau / n`).
    pub fn reset_holding(&mut self, tau_nm: f64, tau_m_nm: f64) {
        if self.mode.uses_dob() {
            self.dob.reset_to_steady_state(tau_nm, tau_m_nm);
        }
        self.prev_tau = None;
        self.rate_filtered = 0.0;
        self.last = ControlOutput::default();
    }

    /// Take `new`'s parameters (gains, mode, reference, DOB filter) at a cycle boundary,
    /// bumplessly: the torque-rate history and the last output carry over; an unchanged DOB that
    /// was running keeps its state; a DOB whose filter changed, or that was idle (pd mode), starts
    /// at its steady state for the last measured tau and command, as at a restart. Allocation-free
    /// (`new` is built elsewhere, off the real-time thread).
    pub fn retune(&mut self, mut new: TorqueController) {
        if self.mode.uses_dob() && self.dob.matrices() == new.dob.matrices() {
            new.dob = self.dob.clone();
        } else {
            new.dob.reset_to_steady_state(self.last.tau, self.last.tau_m);
        }
        new.prev_tau = self.prev_tau;
        new.rate_filtered = self.rate_filtered;
        new.last = self.last;
        *self = new;
    }

    /// One control cycle, following the configured reference. Allocation-free.
    #[inline]
    pub fn step(&mut self, input: &ControlInput) -> ControlOutput {
        let desired = self.reference.at(input.t_s);
        self.step_to(input, desired)
    }

    /// One control cycle towards a desired torque given by the caller (an outer loop: the arm's
    /// gravity compensation). Allocation-free.
    #[inline]
    pub fn step_to(&mut self, input: &ControlInput, desired: Desired) -> ControlOutput {
        let finite = input.t_s.is_finite()
            && input.tau_nm.is_finite()
            && input.motor_velocity_rad_s.is_finite()
            && input.link_velocity_rad_s.is_finite();
        if !finite {
            let mut held = self.last;
            held.flags |= command_flags::INPUT_REJECTED;
            return held;
        }
        let tau = input.tau_nm;
        let tau_rate = match self.rate_source {
            TorqueRateSource::Encoders => self.ks * (input.motor_velocity_rad_s / self.n - input.link_velocity_rad_s),
            TorqueRateSource::FilteredDifference => {
                let raw = self.prev_tau.map_or(0.0, |p| (tau - p) / self.period_s);
                self.prev_tau = Some(tau);
                self.rate_filtered = self.rate_filter_alpha * self.rate_filtered + (1.0 - self.rate_filter_alpha) * raw;
                self.rate_filtered
            }
        };
        let e = desired.tau - tau;
        let mut u = self.kp * e + self.kd * (desired.rate - tau_rate);
        if self.mode == ControlMode::PdDobFf {
            u += (self.nominal.an * desired.tau + desired.accel) / self.nominal.b;
        }
        let (tau_m, d_hat, saturated) = if self.mode.uses_dob() {
            let out = self.dob.step(u, tau, self.limit_nm);
            (out.tau_m, out.d_hat, out.saturated)
        } else {
            let tau_m = u.clamp(-self.limit_nm, self.limit_nm);
            (tau_m, 0.0, tau_m != u)
        };
        let out = ControlOutput {
            tau_d: desired.tau,
            tau_d_rate: desired.rate,
            tau,
            tau_rate,
            e,
            u,
            d_hat,
            tau_m,
            flags: if saturated { command_flags::SATURATED } else { 0 },
        };
        self.last = out;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::config::ControllerParams;

    /// A gain change takes effect in the next step and nothing else jumps: with the DOB filter
    /// unchanged its state (and so d_hat) carries on exactly as without the change.
    #[test]
    fn retune_changes_the_gain_and_keeps_the_dob_state() {
        let cfg = Config { controller: ControllerParams { kp: 1.0, ..Default::default() }, ..Default::default() };
        let mut a = TorqueController::new(&cfg);
        let mut b = TorqueController::new(&cfg);
        let input = |k: u64| ControlInput {
            t_s: k as f64 * 1e-3,
            tau_nm: 0.5 * (k as f64 * 0.01).sin(),
            motor_velocity_rad_s: 0.0,
            link_velocity_rad_s: 0.0,
        };
        for k in 0..200 {
            a.step(&input(k));
            b.step(&input(k));
        }
        let mut faster = cfg.clone();
        faster.controller.kp = 3.0;
        b.retune(TorqueController::new(&faster));
        let (oa, ob) = (a.step(&input(200)), b.step(&input(200)));
        assert_eq!(oa.d_hat, ob.d_hat, "the DOB state carried over");
        assert!((ob.u - oa.u - 2.0 * oa.e).abs() < 1e-12, "u = kp e + ...: the new kp acts at once");
    }

    #[test]
    fn step_reference_has_no_derivative_kick() {
        let r = TorqueReference::new(&ScenarioParams::default());
        assert_eq!(r.at(0.0), Desired { tau: 2.0, rate: 0.0, accel: 0.0 });
    }

    #[test]
    fn tracking_reference_is_eq_12_with_analytic_derivatives() {
        let s = ScenarioParams { reference: Reference::Tracking, ..Default::default() };
        let r = TorqueReference::new(&s);
        let t = 0.3;
        let d = r.at(t);
        assert!((d.tau - 2.0 * (2.0 * t).sin()).abs() < 1e-15);
        assert!((d.rate - 4.0 * (2.0 * t).cos()).abs() < 1e-15);
        assert!((d.accel + 8.0 * (2.0 * t).sin()).abs() < 1e-15);
    }

    #[test]
    fn pd_law_is_eq_11() {
        let cfg = Config {
            controller: flexjoint_common::config::ControllerParams { mode: ControlMode::Pd, ..Default::default() },
            ..Default::default()
        };
        let mut c = TorqueController::new(&cfg);
        // tau' from encoders: ks (th'/n - q') = 114000 (3/300 - 0.005) = 570.
        let out =
            c.step(&ControlInput { t_s: 0.0, tau_nm: 0.5, motor_velocity_rad_s: 3.0, link_velocity_rad_s: 0.005 });
        assert!((out.tau_rate - 570.0).abs() < 1e-9);
        assert!((out.u - (1.0 * 1.5 + 0.005 * (0.0 - 570.0))).abs() < 1e-12);
        assert_eq!(out.tau_m, out.u);
        assert_eq!(out.d_hat, 0.0);
    }

    #[test]
    fn non_finite_input_holds_the_last_safe_output() {
        let mut c = TorqueController::new(&Config::default());
        let good = c.step(&ControlInput { t_s: 0.0, tau_nm: 0.1, ..Default::default() });
        let bad = c.step(&ControlInput { t_s: 0.001, tau_nm: f64::NAN, ..Default::default() });
        assert_eq!(bad.tau_m, good.tau_m);
        assert!(bad.flags & command_flags::INPUT_REJECTED != 0);
        let next = c.step(&ControlInput { t_s: 0.002, tau_nm: 0.1, ..Default::default() });
        assert!(next.flags & command_flags::INPUT_REJECTED == 0 && next.tau_m.is_finite());
    }

    #[test]
    fn saturation_clamps_and_flags() {
        let mut cfg = Config::default();
        cfg.controller.mode = ControlMode::Pd;
        cfg.controller.kp = 1000.0;
        cfg.controller.motor_torque_limit_nm = 10.0;
        let mut c = TorqueController::new(&cfg);
        let out = c.step(&ControlInput::default());
        assert_eq!(out.tau_m, 10.0);
        assert!(out.flags & command_flags::SATURATED != 0);
    }
}
