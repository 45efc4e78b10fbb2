//! The Q filter of the DOB: the binomial Q31 of eq. (10), and its Bode data (the paper's Fig. 3).
//!
//! `Q31(s) = (3 fc s + 1) / (fc s + 1)^3`: order N = 3, relative degree r = 2, so that Q/Pn is
//! realisable for the nominal plant Pn = b/(s^2 + an) of relative degree 2 (eq. 8).
//!
//! With x = w fc: `|Q31(jw)|^2 = (1 + 9 x^2) / (1 + x^2)^3`. (The squared magnitude; |Q31| is its
//! square root.) It has a resonant peak of sqrt(1.6875) = 1.299 (+2.27 dB) at x = 1/sqrt(3)
//! and crosses -3 dB where y = x^2 solves y^3 + 3 y^2 - 15 y - 1 = 0 (x = 1.643).
//! For the disturbance it leaves `1 - Q31 = -(3 x^2 + j x^3)/(1 + j x)^3` (with s = j w), i.e.
//! `|1 - Q31| = x^2 sqrt(9 + x^2) / (1 + x^2)^(3/2)`; at fc = 0.01 s and 10 Hz that is 0.735.

use num_complex::Complex64;
use std::f64::consts::PI;

/// The binomial Q31 filter of eq. (10).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QFilter {
    /// fc, the filter time constant [s].
    pub fc_s: f64,
}

impl QFilter {
    /// Q31 with time constant `fc_s`.
    pub fn q31(fc_s: f64) -> Self {
        Self { fc_s }
    }

    /// Q31(j w).
    pub fn response(&self, omega_rad_s: f64) -> Complex64 {
        let s = Complex64::new(0.0, omega_rad_s * self.fc_s);
        let one = Complex64::new(1.0, 0.0);
        (3.0 * s + one) / ((s + one) * (s + one) * (s + one))
    }

    /// Frequency [Hz] where |Q31| = 1/sqrt(2) (-3 dB), found by bisection above the peak.
    pub fn minus_3db_hz(&self) -> f64 {
        let target = std::f64::consts::FRAC_1_SQRT_2;
        let (mut lo, mut hi) = (self.peak().0 * 2.0 * PI, 1e3 / self.fc_s);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if self.response(mid).norm() > target { lo = mid } else { hi = mid }
        }
        0.5 * (lo + hi) / (2.0 * PI)
    }

    /// The resonant peak: (frequency [Hz], |Q31| there), by golden-section search.
    pub fn peak(&self) -> (f64, f64) {
        let (mut a, mut b) = (1e-3 / self.fc_s, 10.0 / self.fc_s);
        let g = (5f64.sqrt() - 1.0) / 2.0;
        for _ in 0..200 {
            let c = b - g * (b - a);
            let d = a + g * (b - a);
            if self.response(c).norm() > self.response(d).norm() { b = d } else { a = c }
        }
        let w = 0.5 * (a + b);
        (w / (2.0 * PI), self.response(w).norm())
    }

    /// Bode data over `points` log-spaced frequencies from `f_min_hz` to `f_max_hz`.
    pub fn bode(&self, f_min_hz: f64, f_max_hz: f64, points: usize) -> Vec<BodePoint> {
        let n = points.max(2);
        (0..n)
            .map(|i| {
                let f = f_min_hz * (f_max_hz / f_min_hz).powf(i as f64 / (n - 1) as f64);
                let q = self.response(2.0 * PI * f);
                BodePoint {
                    freq_hz: f,
                    q_mag_db: 20.0 * q.norm().log10(),
                    q_phase_deg: q.arg().to_degrees(),
                    one_minus_q_mag_db: 20.0 * (Complex64::new(1.0, 0.0) - q).norm().log10(),
                }
            })
            .collect()
    }
}

/// One frequency of the Bode data. Serialised (`flexjoint bode --csv`), the field names are the
/// CSV columns.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct BodePoint {
    /// Frequency [Hz].
    pub freq_hz: f64,
    /// |Q31| [dB].
    pub q_mag_db: f64,
    /// arg Q31 [deg].
    pub q_phase_deg: f64,
    /// |1 - Q31| [dB]: the DOB's disturbance sensitivity.
    pub one_minus_q_mag_db: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    const FC: f64 = 0.01;

    #[test]
    fn dc_gain_is_one() {
        let q = QFilter::q31(FC).response(0.0);
        assert!((q.re - 1.0).abs() < 1e-15 && q.im.abs() < 1e-15);
    }

    #[test]
    fn magnitude_matches_the_closed_form() {
        let q = QFilter::q31(FC);
        for w in [0.1, 10.0, 57.7, 62.83, 100.0, 164.0, 1000.0, 1e4] {
            let x: f64 = w * FC;
            let closed = ((1.0 + 9.0 * x * x) / (1.0 + x * x).powi(3)).sqrt();
            let got = q.response(w).norm();
            assert!((got - closed).abs() < 1e-12 * closed.max(1e-12), "w {w}: {got} vs {closed}");
        }
    }

    #[test]
    fn minus_3db_frequency_matches_the_cubic() {
        // Independent: y = (w fc)^2 solves y^3 + 3y^2 - 15y - 1 = 0 (from 2 (1 + 9y) = (1 + y)^3);
        // its positive root above the peak, by Newton from y = 3.
        let mut y: f64 = 3.0;
        for _ in 0..50 {
            y -= (y * y * y + 3.0 * y * y - 15.0 * y - 1.0) / (3.0 * y * y + 6.0 * y - 15.0);
        }
        let expected_hz = y.sqrt() / FC / (2.0 * PI);
        let got = QFilter::q31(FC).minus_3db_hz();
        assert!((got - expected_hz).abs() < 1e-6, "{got} vs {expected_hz}");
        assert!((expected_hz - 26.14).abs() < 0.01);
    }

    #[test]
    fn peak_is_at_x_one_over_sqrt_3() {
        let (f, mag) = QFilter::q31(FC).peak();
        let expected_hz = (1.0 / 3f64.sqrt()) / FC / (2.0 * PI);
        assert!((f - expected_hz).abs() < 1e-4, "{f} vs {expected_hz}");
        assert!((mag - 1.6875f64.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn disturbance_sensitivity_at_10_hz() {
        let x: f64 = 20.0 * PI * FC;
        let closed = x * x * (9.0 + x * x).sqrt() / (1.0 + x * x).powf(1.5);
        let q = QFilter::q31(FC).response(20.0 * PI);
        assert!(((Complex64::new(1.0, 0.0) - q).norm() - closed).abs() < 1e-12);
        assert!((closed - 0.735).abs() < 1e-3);
    }
}
