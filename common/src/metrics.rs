//! Tracking metrics of a run, one definition for `simulate`, `launch` and `report`.
//!
//! All metrics are taken over the window 0.5 s <= t < end (the first half second is the start
//! transient; a sample within 1 ns before 0.5 s counts as inside: the plant's time is a sum of
//! floating-point steps, and which side of 0.5 s the sample k = 500 lands on must not depend on
//! the integration step), from one row per control sample:
//! - `rms_e`, `max_abs_e`: of e = tau_d - tau [Nm];
//! - `ss_err`: mean e over the last 1 s (the last round(1 s / period) samples), step only [Nm];
//! - `tone_amp`: least-squares amplitude of the disturbance frequency in e, over the largest whole
//!   number of disturbance periods that fits the window (a run that ends on a period boundary uses
//!   all of them), fitted together with a constant and — in the tracking scenario — the tracking
//!   frequency, so that the tracking error at that frequency does not leak into it [Nm];
//! - `rms_tau_m`, `max_abs_tau_m`: of the motor command [Nm].

use crate::config::{Config, Reference};
use serde::Serialize;

/// Start of the metrics window [s].
pub const WINDOW_START_S: f64 = 0.5;

/// How far before [`WINDOW_START_S`] a sample's time may be and still count as inside [s].
pub const WINDOW_TOLERANCE_S: f64 = 1e-9;

/// The metrics of one run. `None` where a metric does not apply (no samples, no tone, not a step).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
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

/// Compute the metrics from time, error and command traces of equal length.
/// `tone_rad_s` = 0 disables `tone_amp`; `is_step` enables `ss_err`. `period_s` is the sample
/// period (it sizes the last-second window of `ss_err`).
pub fn tracking_metrics(
    t_s: &[f64],
    e: &[f64],
    tau_m: &[f64],
    tone_rad_s: f64,
    is_step: bool,
    period_s: f64,
) -> TrackingMetrics {
    assert!(t_s.len() == e.len() && e.len() == tau_m.len(), "traces of unequal length");
    let mut acc = TrackingAccumulator::new(tone_rad_s, is_step, period_s);
    for i in 0..t_s.len() {
        acc.push(t_s[i], e[i], tau_m[i]);
    }
    acc.finish()
}

/// Regressors of the tone fit: constant, cos/sin of the disturbance, cos/sin of the reference.
const FIT: usize = 5;

/// The same metrics computed online, one sample at a time, in constant memory and without
/// allocating after construction: the real-time controller keeps one of these in its loop.
#[derive(Debug, Clone)]
pub struct TrackingAccumulator {
    tone_rad_s: f64,
    reference_rad_s: f64,
    period_s: f64,
    last_t: f64,
    is_step: bool,
    n: usize,
    sum_e2: f64,
    max_e: f64,
    sum_tm2: f64,
    max_tm: f64,
    // Last second of e for ss_err: a ring of round(1 s / period) samples.
    last_second: Vec<f64>,
    ring_pos: usize,
    ring_len: usize,
    // Tone fit: normal equations of e ~ c0 + a cos(wt) + b sin(wt) [+ c cos(wr t) + d sin(wr t)],
    // accumulated from the first sample in the window; `whole` is a snapshot taken at the last
    // completed disturbance period.
    tone_t0: Option<f64>,
    tone_periods: u64,
    tone_sums: Normal,
    tone_whole: Option<Normal>,
}

/// Normal equations (M, r) of the tone fit.
type Normal = ([[f64; FIT]; FIT], [f64; FIT]);

impl TrackingAccumulator {
    /// An empty accumulator (allocates the last-second ring here, once).
    pub fn new(tone_rad_s: f64, is_step: bool, period_s: f64) -> Self {
        let ring = ((1.0 / period_s).round() as usize).max(1);
        Self {
            tone_rad_s,
            reference_rad_s: 0.0,
            period_s,
            last_t: f64::NAN,
            is_step,
            n: 0,
            sum_e2: 0.0,
            max_e: 0.0,
            sum_tm2: 0.0,
            max_tm: 0.0,
            last_second: vec![0.0; ring],
            ring_pos: 0,
            ring_len: 0,
            tone_t0: None,
            tone_periods: 0,
            tone_sums: ([[0.0; FIT]; FIT], [0.0; FIT]),
            tone_whole: None,
        }
    }

    /// The accumulator of a run of `cfg`: the disturbance tone (if any), `ss_err` for a step, and
    /// in the tracking scenario the tracking frequency as a second regressor of the tone fit.
    pub fn for_run(cfg: &Config) -> Self {
        let tone = if cfg.disturbance.amplitude != 0.0 { cfg.disturbance.frequency_rad_per_s } else { 0.0 };
        let mut acc = Self::new(tone, cfg.scenario.reference == Reference::Step, cfg.timing.period_s);
        if cfg.scenario.reference == Reference::Tracking {
            acc = acc.with_reference_tone(cfg.scenario.tracking_frequency_rad_per_s);
        }
        acc
    }

    /// Fit `rad_s` (the reference's frequency) too, so that tracking error at that frequency is
    /// not counted as disturbance tone. Ignored if 0 or equal to the disturbance frequency.
    pub fn with_reference_tone(mut self, rad_s: f64) -> Self {
        if rad_s > 0.0 && (rad_s - self.tone_rad_s).abs() > 1e-9 * self.tone_rad_s {
            self.reference_rad_s = rad_s;
        }
        self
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
        if self.tone_rad_s > 0.0 {
            let t0 = *self.tone_t0.get_or_insert(t_s);
            let period = std::f64::consts::TAU / self.tone_rad_s;
            // Entering period m+1: the sums so far cover m whole periods.
            let m = ((t_s - t0) / period).floor() as u64;
            if m > self.tone_periods {
                self.tone_periods = m;
                self.tone_whole = Some(self.tone_sums);
            }
            let (wd, wr) = (self.tone_rad_s * t_s, self.reference_rad_s * t_s);
            let basis = if self.reference_rad_s > 0.0 {
                [1.0, wd.cos(), wd.sin(), wr.cos(), wr.sin()]
            } else {
                [1.0, wd.cos(), wd.sin(), 0.0, 0.0]
            };
            let (mm, r) = &mut self.tone_sums;
            for j in 0..FIT {
                r[j] += basis[j] * e;
                for k in 0..FIT {
                    mm[j][k] += basis[j] * basis[k];
                }
            }
            self.last_t = t_s;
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
        let ss_err = (self.is_step && self.ring_len > 0)
            .then(|| self.last_second.iter().take(self.ring_len).sum::<f64>() / self.ring_len as f64);
        TrackingMetrics {
            samples: self.n,
            rms_e: Some((self.sum_e2 / n).sqrt()),
            max_abs_e: Some(self.max_e),
            ss_err,
            tone_amp: self.whole_periods().and_then(|(m, r)| tone_amplitude(&m, &r, self.reference_rad_s > 0.0)),
            rms_tau_m: Some((self.sum_tm2 / n).sqrt()),
            max_abs_tau_m: Some(self.max_tm),
        }
    }
}

impl TrackingAccumulator {
    /// The normal equations over the whole disturbance periods: the snapshot at the last period
    /// boundary crossed, or all the sums if the samples end on a boundary (within half a sample).
    fn whole_periods(&self) -> Option<Normal> {
        let t0 = self.tone_t0?;
        let period = std::f64::consts::TAU / self.tone_rad_s;
        let covered = self.last_t + self.period_s - t0;
        if covered >= (self.tone_periods + 1) as f64 * period - 0.5 * self.period_s {
            Some(self.tone_sums)
        } else {
            self.tone_whole
        }
    }
}

/// Solve the normal equations (3 regressors, or 5 with the reference) by Gaussian elimination
/// with partial pivoting; returns the disturbance tone's sqrt(a^2 + b^2).
fn tone_amplitude(m: &[[f64; FIT]; FIT], r: &[f64; FIT], with_reference: bool) -> Option<f64> {
    let n = if with_reference { 5 } else { 3 };
    let (mut a, mut b) = (*m, *r);
    let scale = (0..n).map(|i| a[i][i].abs()).fold(0.0, f64::max);
    for col in 0..n {
        let piv = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() <= 1e-12 * scale.max(1e-300) {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        let (pivot_row, pivot_b) = (a[col], b[col]);
        for row in col + 1..n {
            let f = a[row][col] / pivot_row[col];
            for (x, p) in a[row][col..n].iter_mut().zip(&pivot_row[col..n]) {
                *x -= f * p;
            }
            b[row] -= f * pivot_b;
        }
    }
    let mut x = [0.0; FIT];
    for row in (0..n).rev() {
        let s: f64 = (row + 1..n).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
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
        let m = tracking_metrics(&t, &e, &e, w, true, dt);
        assert!((m.tone_amp.unwrap() - 0.7).abs() < 2e-3, "{:?}", m.tone_amp);
        assert!((m.ss_err.unwrap() - 0.3).abs() < 0.02, "{:?}", m.ss_err);
        assert_eq!(m.samples, 9_500);
        let mx = m.max_abs_e.unwrap();
        assert!(mx <= 1.1 + 1e-12 && mx > 1.09);
    }

    /// Issue #17 item 16: a known tone plus a component at the tracking frequency and a decaying
    /// transient; the tracking component must not leak into the tone.
    #[test]
    fn the_tracking_frequency_does_not_leak_into_the_tone() {
        let (dt, w, wr) = (1e-3, 20.0 * std::f64::consts::PI, 2.0);
        let t: Vec<f64> = (0..2_500).map(|k| k as f64 * dt).collect();
        let e: Vec<f64> = t
            .iter()
            .map(|&t| 0.05 * (w * t + 0.4).sin() + 3.0 * (wr * t + 1.0).sin() + 0.5 * (-t / 0.4).exp())
            .collect();
        let mut acc = TrackingAccumulator::new(w, false, dt).with_reference_tone(wr);
        let mut plain = TrackingAccumulator::new(w, false, dt);
        for (&t, &e) in t.iter().zip(&e) {
            acc.push(t, e, 0.0);
            plain.push(t, e, 0.0);
        }
        let (fit, leaky) = (acc.finish().tone_amp.unwrap(), plain.finish().tone_amp.unwrap());
        assert!((fit - 0.05).abs() < 2e-3, "tone {fit} (true 0.05)");
        assert!((leaky - 0.05).abs() > 2e-3, "the 3-regressor fit should show the leak here: {leaky}");
    }

    /// Issue #17 item 16: a run that ends on a period boundary uses its last period too.
    #[test]
    fn every_whole_period_up_to_the_end_is_used() {
        let (dt, w) = (1e-3, 20.0 * std::f64::consts::PI);
        // 0.5 s ..< 1.0 s: exactly 5 disturbance periods of 0.1 s; the last one is louder.
        let mut acc = TrackingAccumulator::new(w, false, dt);
        for k in 500..1000 {
            let t = k as f64 * dt;
            let amp = if k >= 900 { 1.7 } else { 0.7 };
            acc.push(t, amp * (w * t).sin(), 0.0);
        }
        let a = acc.finish().tone_amp.unwrap();
        assert!((a - 0.9).abs() < 1e-3, "mean amplitude over all 5 periods is 0.9, got {a}");
    }

    #[test]
    fn for_run_fits_the_reference_only_when_tracking() {
        let mut cfg = Config::default();
        assert_eq!(TrackingAccumulator::for_run(&cfg).reference_rad_s, 0.0);
        cfg.scenario.reference = Reference::Tracking;
        assert_eq!(TrackingAccumulator::for_run(&cfg).reference_rad_s, cfg.scenario.tracking_frequency_rad_per_s);
    }

    #[test]
    fn empty_window_gives_none() {
        let m = tracking_metrics(&[0.0, 0.1], &[1.0, 1.0], &[0.0, 0.0], 1.0, true, 1e-3);
        assert_eq!(m.samples, 0);
        assert!(m.rms_e.is_none());
    }
}
