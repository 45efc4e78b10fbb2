//! Tracking metrics of a run, one definition for `simulate`, `launch` and `report`.
//!
//! All metrics are taken over the window 0.5 s <= t < end (the first half second is the start
//! transient; a sample within 1 ns before 0.5 s counts as inside: the plant's time is a sum of
//! floating-point steps, and which side of 0.5 s the sample k = 500 lands on must not depend on
//! the integration step), from one row per control sample:
//! - `rms_e`, `max_abs_e`: of e = tau_d - tau [Nm];
//! - `ss_err`: mean e over the last 1 s (the last round(1 s / period) samples), step only [Nm];
//! - `tone_amp`: least-squares amplitude of the disturbance frequency in e, over the largest whole
//!   number of disturbance periods that fits the window (a sample covers one control period, so a
//!   run that ends on a period boundary uses its last period too) [Nm]. The fit is
//!   e ≈ c + a cos(w_d t) + b sin(w_d t) (+ a' cos(w_r t) + b' sin(w_r t) in `tracking`, whose
//!   reference frequency w_r leaves a tracking error at w_r that, over whole *disturbance* periods,
//!   is not orthogonal to the tone and would otherwise leak into its amplitude);
//! - `rms_tau_m`, `max_abs_tau_m`: of the motor command [Nm].

use crate::config::{Config, Reference};
use serde::Serialize;

/// Start of the metrics window [s].
pub const WINDOW_START_S: f64 = 0.5;

/// How far before [`WINDOW_START_S`] a sample's time may be and still count as inside [s].
pub const WINDOW_TOLERANCE_S: f64 = 1e-9;

/// The metrics of one run. `None` where a metric does not apply (no samples, no tone, not a step).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct TrackingMetrics {
    /// Samples in the window.
    pub samples: usize,
    /// RMS of e [Nm].
    pub rms_e: Option<f64>,
    /// max |e| [Nm].
    pub max_abs_e: Option<f64>,
    /// Mean e over the last 1 s (step scenario) [Nm].
    pub ss_err: Option<f64>,
    /// Amplitude of the disturbance tone in e [Nm].
    pub tone_amp: Option<f64>,
    /// RMS of tau_m [Nm].
    pub rms_tau_m: Option<f64>,
    /// max |tau_m| [Nm].
    pub max_abs_tau_m: Option<f64>,
}

/// What the metrics look for in a run: defined once from the config for `simulate`, the
/// controller and `report`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricsSpec {
    /// Disturbance frequency [rad/s]; 0 disables `tone_amp`.
    pub tone_rad_s: f64,
    /// Reference frequency fitted beside the tone [rad/s]; 0 = none (step scenario).
    pub tracking_rad_s: f64,
    /// Step scenario: enables `ss_err`.
    pub is_step: bool,
    /// Sample period [s] (sizes the last-second window of `ss_err`; a sample covers one period).
    pub period_s: f64,
}

impl MetricsSpec {
    /// The metrics of a run under `cfg`.
    pub fn of(cfg: &Config) -> Self {
        let tracking = cfg.scenario.reference == Reference::Tracking;
        Self {
            tone_rad_s: if cfg.disturbance.amplitude != 0.0 { cfg.disturbance.frequency_rad_per_s } else { 0.0 },
            tracking_rad_s: if tracking { cfg.scenario.tracking_frequency_rad_per_s } else { 0.0 },
            is_step: cfg.scenario.reference == Reference::Step,
            period_s: cfg.timing.period_s,
        }
    }
}

/// Compute the metrics from time, error and command traces of equal length.
pub fn tracking_metrics(t_s: &[f64], e: &[f64], tau_m: &[f64], spec: MetricsSpec) -> TrackingMetrics {
    assert!(t_s.len() == e.len() && e.len() == tau_m.len(), "traces of unequal length");
    let mut acc = TrackingAccumulator::new(spec);
    for i in 0..t_s.len() {
        acc.push(t_s[i], e[i], tau_m[i]);
    }
    acc.finish()
}

/// The same metrics computed online, one sample at a time, in constant memory and without
/// allocating after construction: the real-time controller keeps one of these in its loop.
#[derive(Debug, Clone)]
pub struct TrackingAccumulator {
    spec: MetricsSpec,
    /// Regressors of the tone fit: 3 (offset, tone) or 5 (+ the reference frequency).
    regressors: usize,
    n: usize,
    sum_e2: f64,
    max_e: f64,
    sum_tm2: f64,
    max_tm: f64,
    // Last second of e for ss_err: a ring of round(1 s / period) samples.
    last_second: Vec<f64>,
    ring_pos: usize,
    ring_len: usize,
    // Tone fit: normal equations of e ~ c0 + a cos(wt) + b sin(wt) (+ the reference frequency),
    // accumulated from the first sample in the window; `whole` is a snapshot taken at the last
    // completed disturbance period.
    tone_t0: Option<f64>,
    tone_last_t: f64,
    tone_periods: u64,
    tone_sums: NormalEquations,
    tone_whole: Option<NormalEquations>,
}

/// Largest number of regressors of the tone fit.
const MAX_REGRESSORS: usize = 5;

/// Normal equations (X^T X, X^T y) of a least-squares fit with up to [`MAX_REGRESSORS`] regressors.
type NormalEquations = ([[f64; MAX_REGRESSORS]; MAX_REGRESSORS], [f64; MAX_REGRESSORS]);

impl TrackingAccumulator {
    /// The accumulator of a run under `cfg` ([`MetricsSpec::of`]).
    pub fn for_run(cfg: &Config) -> Self {
        Self::new(MetricsSpec::of(cfg))
    }

    /// An empty accumulator (allocates the last-second ring here, once).
    pub fn new(spec: MetricsSpec) -> Self {
        let ring = ((1.0 / spec.period_s).round() as usize).max(1);
        // A reference at the tone's own frequency is the same regressor: fit it once.
        let separate = spec.tracking_rad_s > 0.0 && (spec.tracking_rad_s - spec.tone_rad_s).abs() > 1e-9;
        Self {
            spec,
            regressors: if separate { 5 } else { 3 },
            n: 0,
            sum_e2: 0.0,
            max_e: 0.0,
            sum_tm2: 0.0,
            max_tm: 0.0,
            last_second: vec![0.0; ring],
            ring_pos: 0,
            ring_len: 0,
            tone_t0: None,
            tone_last_t: 0.0,
            tone_periods: 0,
            tone_sums: ([[0.0; MAX_REGRESSORS]; MAX_REGRESSORS], [0.0; MAX_REGRESSORS]),
            tone_whole: None,
        }
    }

    /// Add one control sample. Samples before [`WINDOW_START_S`] are ignored. Allocation-free.
    #[inline]
    pub fn push(&mut self, t_s: f64, e: f64, tau_m: f64) {
        if t_s.is_nan() || t_s < WINDOW_START_S - WINDOW_TOLERANCE_S || !e.is_finite() || !tau_m.is_finite() {
            return;
        }
        self.n += 1;
        self.sum_e2 += e * e;
        self.max_e = self.max_e.max(e.abs());
        self.sum_tm2 += tau_m * tau_m;
        self.max_tm = self.max_tm.max(tau_m.abs());
        let cap = self.last_second.len();
        self.last_second[self.ring_pos] = e;
        self.ring_pos = (self.ring_pos + 1) % cap;
        self.ring_len = (self.ring_len + 1).min(cap);
        let (w, wr) = (self.spec.tone_rad_s, self.spec.tracking_rad_s);
        if w > 0.0 {
            let t0 = *self.tone_t0.get_or_insert(t_s);
            let period = std::f64::consts::TAU / w;
            // Entering period m+1: the sums so far cover m whole periods.
            let m = ((t_s - t0 + WINDOW_TOLERANCE_S) / period).floor() as u64;
            if m > self.tone_periods {
                self.tone_periods = m;
                self.tone_whole = Some(self.tone_sums);
            }
            self.tone_last_t = t_s;
            let n = self.regressors;
            let (cr, sr) = if n == 5 { ((wr * t_s).cos(), (wr * t_s).sin()) } else { (0.0, 0.0) };
            let basis = [1.0, (w * t_s).cos(), (w * t_s).sin(), cr, sr];
            let (mm, r) = &mut self.tone_sums;
            for j in 0..n {
                r[j] += basis[j] * e;
                for k in 0..n {
                    mm[j][k] += basis[j] * basis[k];
                }
            }
        }
    }

    /// Samples taken so far (in the window).
    pub fn samples(&self) -> usize {
        self.n
    }

    /// RMS of e so far [Nm] (for live displays).
    pub fn rms_e(&self) -> Option<f64> {
        (self.n > 0).then(|| (self.sum_e2 / self.n as f64).sqrt())
    }

    /// The metrics of the samples pushed so far.
    pub fn finish(&self) -> TrackingMetrics {
        if self.n == 0 {
            return TrackingMetrics::default();
        }
        let n = self.n as f64;
        let ss_err = (self.spec.is_step && self.ring_len > 0)
            .then(|| self.last_second.iter().take(self.ring_len).sum::<f64>() / self.ring_len as f64);
        TrackingMetrics {
            samples: self.n,
            rms_e: Some((self.sum_e2 / n).sqrt()),
            max_abs_e: Some(self.max_e),
            ss_err,
            tone_amp: self.whole_periods().and_then(|(m, r)| tone_amplitude(&m, &r, self.regressors)),
            rms_tau_m: Some((self.sum_tm2 / n).sqrt()),
            max_abs_tau_m: Some(self.max_tm),
        }
    }
}

impl TrackingAccumulator {
    /// The normal equations over the largest whole number of disturbance periods: the snapshot at
    /// the last period boundary crossed, or all the sums if the last sample completes a period
    /// (each sample stands for one control period: it covers [t, t + period)).
    fn whole_periods(&self) -> Option<NormalEquations> {
        let t0 = self.tone_t0?;
        let period = std::f64::consts::TAU / self.spec.tone_rad_s;
        let covered = self.tone_last_t + self.spec.period_s - t0;
        let m_end = ((covered + WINDOW_TOLERANCE_S) / period).floor() as u64;
        if m_end > self.tone_periods { Some(self.tone_sums) } else { self.tone_whole }
    }
}

/// Solve the first `n` normal equations (Gaussian elimination with partial pivoting); returns the
/// tone's amplitude sqrt(a^2 + b^2) (coefficients 1 and 2), None if the system is singular.
fn tone_amplitude(m: &[[f64; MAX_REGRESSORS]; MAX_REGRESSORS], r: &[f64; MAX_REGRESSORS], n: usize) -> Option<f64> {
    let (mut a, mut b) = (*m, *r);
    let scale = (0..n).map(|i| a[i][i].abs()).fold(0.0, f64::max);
    for col in 0..n {
        let pivot = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() <= 1e-12 * scale.max(f64::MIN_POSITIVE) {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        let (pivot_row, pivot_b) = (a[col], b[col]);
        for row in col + 1..n {
            let f = a[row][col] / pivot_row[col];
            for (x, p) in a[row][col..n].iter_mut().zip(&pivot_row[col..n]) {
                *x -= f * p;
            }
            b[row] -= f * pivot_b;
        }
    }
    let mut x = [0.0; MAX_REGRESSORS];
    for row in (0..n).rev() {
        let tail: f64 = (row + 1..n).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - tail) / a[row][row];
    }
    Some(x[1].hypot(x[2]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_known_tone_offset_and_rms() {
        let dt = 1e-3;
        let t: Vec<f64> = (0..10_000).map(|k| k as f64 * dt).collect();
        let w = 20.0 * std::f64::consts::PI;
        let e: Vec<f64> = t.iter().map(|&t| 0.3 + 0.7 * (w * t + 0.4).sin() + 0.1 * (3.0 * t).sin()).collect();
        let spec = MetricsSpec { tone_rad_s: w, tracking_rad_s: 0.0, is_step: true, period_s: dt };
        let m = tracking_metrics(&t, &e, &e, spec);
        assert!((m.tone_amp.unwrap() - 0.7).abs() < 2e-3, "{:?}", m.tone_amp);
        assert!((m.ss_err.unwrap() - 0.3).abs() < 0.02, "{:?}", m.ss_err);
        assert_eq!(m.samples, 9_500);
        let mx = m.max_abs_e.unwrap();
        assert!(mx <= 1.1 + 1e-12 && mx > 1.09);
    }

    /// A known tone (0.7 Nm at 10 Hz) plus a large tracking-frequency component (5 Nm at
    /// 2 rad/s, as the tracking scenario leaves) and a decaying transient: the 3-regressor fit
    /// reads the leak as tone, the fit with the reference frequency recovers 0.7 Nm.
    #[test]
    fn tracking_frequency_does_not_leak_into_the_tone() {
        let dt = 1e-3;
        let (w, wr) = (20.0 * std::f64::consts::PI, 2.0);
        let t: Vec<f64> = (0..5_000).map(|k| k as f64 * dt).collect();
        let e: Vec<f64> = t
            .iter()
            .map(|&t| 0.7 * (w * t + 1.1).sin() + 5.0 * (wr * t + 0.3).sin() + 3.0 * (-t / 0.2).exp())
            .collect();
        let with = MetricsSpec { tone_rad_s: w, tracking_rad_s: wr, is_step: false, period_s: dt };
        let without = MetricsSpec { tracking_rad_s: 0.0, ..with };
        let a = tracking_metrics(&t, &e, &e, with).tone_amp.unwrap();
        let b = tracking_metrics(&t, &e, &e, without).tone_amp.unwrap();
        assert!((a - 0.7).abs() < 0.01, "with the reference regressor: {a} (without: {b})");
        assert!((b - 0.7).abs() > 0.02, "the old fit leaked the tracking error into the tone: {b}");
    }

    /// 0.5 s ..< 5.0 s at 1 ms is 45 whole periods of 10 Hz: the last one ends with the last sample
    /// and is used. Its content differs from the rest, so dropping it would change the amplitude.
    #[test]
    fn the_last_whole_period_is_used() {
        let dt = 1e-3;
        let w = 20.0 * std::f64::consts::PI;
        let t: Vec<f64> = (0..5_000).map(|k| k as f64 * dt).collect();
        // Amplitude 1 except in the last period (4.9 s ..< 5.0 s), where it is 10.
        let e: Vec<f64> = t.iter().map(|&t| if t >= 4.9 - 1e-9 { 10.0 } else { 1.0 } * (w * t).sin()).collect();
        let spec = MetricsSpec { tone_rad_s: w, tracking_rad_s: 0.0, is_step: false, period_s: dt };
        let amp = tracking_metrics(&t, &e, &e, spec).tone_amp.unwrap();
        // 44 periods of 1 and one of 10: the fitted amplitude is the mean, (44 + 10) / 45.
        assert!((amp - 54.0 / 45.0).abs() < 1e-6, "{amp}");
    }

    #[test]
    fn empty_window_gives_none() {
        let spec = MetricsSpec { tone_rad_s: 1.0, tracking_rad_s: 0.0, is_step: true, period_s: 1e-3 };
        let m = tracking_metrics(&[0.0, 0.1], &[1.0, 1.0], &[0.0, 0.0], spec);
        assert_eq!(m.samples, 0);
        assert!(m.rms_e.is_none());
    }
}
