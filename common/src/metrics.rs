//! Tracking metrics of a run, one definition for `simulate`, `launch` and `report`.
//!
//! All metrics are taken over the window 0.5 s <= t < end (the first half second is the start
//! transient), from one row per control sample:
//! - `rms_e`, `max_abs_e`: of e = tau_d - tau [Nm];
//! - `ss_err`: mean e over the last 1 s, step scenario only [Nm];
//! - `tone_amp`: least-squares amplitude of the disturbance frequency in e, over the largest whole
//!   number of disturbance periods that fits the window [Nm];
//! - `rms_tau_m`, `max_abs_tau_m`: of the motor command [Nm].

use serde::Serialize;

/// Start of the metrics window [s].
pub const WINDOW_START_S: f64 = 0.5;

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
/// `tone_rad_s` = 0 disables `tone_amp`; `is_step` enables `ss_err`.
pub fn tracking_metrics(
    t_s: &[f64],
    e: &[f64],
    tau_m: &[f64],
    tone_rad_s: f64,
    is_step: bool,
) -> TrackingMetrics {
    assert!(
        t_s.len() == e.len() && e.len() == tau_m.len(),
        "traces of unequal length"
    );
    let idx: Vec<usize> = (0..t_s.len())
        .filter(|&i| t_s[i] >= WINDOW_START_S)
        .collect();
    if idx.is_empty() {
        return TrackingMetrics::default();
    }
    let rms = |v: &[f64]| (idx.iter().map(|&i| v[i] * v[i]).sum::<f64>() / idx.len() as f64).sqrt();
    let max_abs = |v: &[f64]| idx.iter().map(|&i| v[i].abs()).fold(0.0, f64::max);
    let t_end = t_s[*idx.last().unwrap()];
    let ss_err = if is_step {
        let last: Vec<usize> = idx
            .iter()
            .copied()
            .filter(|&i| t_s[i] > t_end - 1.0)
            .collect();
        Some(last.iter().map(|&i| e[i]).sum::<f64>() / last.len() as f64)
    } else {
        None
    };
    TrackingMetrics {
        samples: idx.len(),
        rms_e: Some(rms(e)),
        max_abs_e: Some(max_abs(e)),
        ss_err,
        tone_amp: tone_amplitude(t_s, e, &idx, tone_rad_s),
        rms_tau_m: Some(rms(tau_m)),
        max_abs_tau_m: Some(max_abs(tau_m)),
    }
}

/// Least-squares fit e ≈ c0 + a cos(w t) + b sin(w t) over whole periods; returns sqrt(a^2 + b^2).
fn tone_amplitude(t_s: &[f64], e: &[f64], idx: &[usize], w: f64) -> Option<f64> {
    if w <= 0.0 {
        return None;
    }
    let period = std::f64::consts::TAU / w;
    let t0 = t_s[idx[0]];
    let span = t_s[*idx.last().unwrap()] - t0;
    let whole = (span / period).floor();
    if whole < 1.0 {
        return None;
    }
    let t1 = t0 + whole * period;
    // Normal equations of the 3-parameter fit (3x3, solved by Cramer's rule).
    let mut m = [[0.0f64; 3]; 3];
    let mut r = [0.0f64; 3];
    for &i in idx.iter().filter(|&&i| t_s[i] < t1) {
        let basis = [1.0, (w * t_s[i]).cos(), (w * t_s[i]).sin()];
        for j in 0..3 {
            r[j] += basis[j] * e[i];
            for k in 0..3 {
                m[j][k] += basis[j] * basis[k];
            }
        }
    }
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    if d.abs() < 1e-12 {
        return None;
    }
    let coef = |col: usize| {
        let mut mc = m;
        for (row, rv) in mc.iter_mut().zip(r) {
            row[col] = rv;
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
        let e: Vec<f64> = t
            .iter()
            .map(|&t| 0.3 + 0.7 * (w * t + 0.4).sin() + 0.1 * (3.0 * t).sin())
            .collect();
        let m = tracking_metrics(&t, &e, &e, w, true);
        assert!((m.tone_amp.unwrap() - 0.7).abs() < 2e-3, "{:?}", m.tone_amp);
        assert!((m.ss_err.unwrap() - 0.3).abs() < 0.02, "{:?}", m.ss_err);
        assert_eq!(m.samples, 9_500);
        let mx = m.max_abs_e.unwrap();
        assert!(mx <= 1.1 + 1e-12 && mx > 1.09);
    }

    #[test]
    fn empty_window_gives_none() {
        let m = tracking_metrics(&[0.0, 0.1], &[1.0, 1.0], &[0.0, 0.0], 1.0, true);
        assert_eq!(m.samples, 0);
        assert!(m.rms_e.is_none());
    }
}
