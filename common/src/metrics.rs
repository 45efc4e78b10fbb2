//! Tracking metrics of a run, one definition for `simulate`, `launch` and `report`.
//!
//! All metrics are taken over the window 0.5 s <= t < end (the first half second is the start
//! transient; a sample within 1 ns before 0.5 s counts as inside: the plant's time is a sum of
//! floating-point steps, and which side of 0.5 s the sample k = 500 lands on must not depend on
//! the integration step), from one row per control sample:
//! - `rms_e`, `max_abs_e`: of e = tau_d - tau [Nm];
//! - `ss_err`: mean e over the last 1 s (the last round(1 s / period) samples), step only [Nm];
//! - `tone_amp`: least-squares amplitude of the disturbance frequency in e, over the largest whole
//!   number of disturbance periods that fits the window [Nm];
//! - `rms_tau_m`, `max_abs_tau_m`: of the motor command [Nm].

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

/// The same metrics computed online, one sample at a time, in constant memory and without
/// allocating after construction: the real-time controller keeps one of these in its loop.
#[derive(Debug, Clone)]
pub struct TrackingAccumulator {
    tone_rad_s: f64,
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
    // Tone fit: normal equations of e ~ c0 + a cos(wt) + b sin(wt), accumulated from the first
    // sample in the window; `whole` is a snapshot taken at the last completed disturbance period.
    tone_t0: Option<f64>,
    tone_periods: u64,
    tone_sums: ([[f64; 3]; 3], [f64; 3]),
    tone_whole: Option<([[f64; 3]; 3], [f64; 3])>,
}

impl TrackingAccumulator {
    /// An empty accumulator (allocates the last-second ring here, once).
    pub fn new(tone_rad_s: f64, is_step: bool, period_s: f64) -> Self {
        let ring = ((1.0 / period_s).round() as usize).max(1);
        Self {
            tone_rad_s,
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
            tone_sums: ([[0.0; 3]; 3], [0.0; 3]),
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
        if self.tone_rad_s > 0.0 {
            let t0 = *self.tone_t0.get_or_insert(t_s);
            let period = std::f64::consts::TAU / self.tone_rad_s;
            // Entering period m+1: the sums so far cover m whole periods.
            let m = ((t_s - t0) / period).floor() as u64;
            if m > self.tone_periods {
                self.tone_periods = m;
                self.tone_whole = Some(self.tone_sums);
            }
            let basis = [1.0, (self.tone_rad_s * t_s).cos(), (self.tone_rad_s * t_s).sin()];
            let (mm, r) = &mut self.tone_sums;
            for j in 0..3 {
                r[j] += basis[j] * e;
                for k in 0..3 {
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
        let ss_err = (self.is_step && self.ring_len > 0)
            .then(|| self.last_second.iter().take(self.ring_len).sum::<f64>() / self.ring_len as f64);
        TrackingMetrics {
            samples: self.n,
            rms_e: Some((self.sum_e2 / n).sqrt()),
            max_abs_e: Some(self.max_e),
            ss_err,
            tone_amp: self.tone_whole.and_then(|(m, r)| tone_amplitude(&m, &r)),
            rms_tau_m: Some((self.sum_tm2 / n).sqrt()),
            max_abs_tau_m: Some(self.max_tm),
        }
    }
}

/// Solve the 3x3 normal equations (Cramer's rule); returns sqrt(a^2 + b^2).
fn tone_amplitude(m: &[[f64; 3]; 3], r: &[f64; 3]) -> Option<f64> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(m);
    if d.abs() < 1e-12 {
        return None;
    }
    let coef = |col: usize| {
        let mut mc = *m;
        for (row, rv) in mc.iter_mut().zip(r) {
            row[col] = *rv;
        }
        det(&mc) / d
    };
    Some(coef(1).hypot(coef(2)))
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

    #[test]
    fn empty_window_gives_none() {
        let m = tracking_metrics(&[0.0, 0.1], &[1.0, 1.0], &[0.0, 0.0], 1.0, true, 1e-3);
        assert_eq!(m.samples, 0);
        assert!(m.rms_e.is_none());
    }
}
