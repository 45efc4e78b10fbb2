//! The figures flexjoint draws, built from plain columns: one control run in the layout of the
//! paper's Figs. 5–8, its parts for `report --plot`, the Q31 Bode plot of Fig. 3, and a wake-up
//! latency histogram.
//!
//! Conventions, from the paper: desired values dashed, measured solid. The disturbance panel plots
//! the DOB's estimate d̂ against the true input disturbance Td of Fig. 2 (for the `motor` placement
//! Td = −ρm): d̂ also contains the model error the DOB removes (gravity, bm, the Jl error), so the
//! two differ by that, not only by the Q filter's lag.

use crate::{Figure, Legend, Line, Panel, Scale, Stroke};

/// The columns of a control run, one entry per control sample.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunTraces {
    /// Scenario time [s].
    pub t_s: Vec<f64>,
    /// Desired joint torque tau_d [Nm].
    pub tau_d_nm: Vec<f64>,
    /// Measured joint torque tau [Nm].
    pub tau_nm: Vec<f64>,
    /// DOB estimate d_hat [Nm] (zero without DOB).
    pub d_hat_nm: Vec<f64>,
    /// True input disturbance Td as the DOB sees it [Nm] (NaN where unknown, e.g. a real joint).
    pub td_nm: Vec<f64>,
    /// Motor torque command tau_m [Nm].
    pub tau_m_nm: Vec<f64>,
}

impl RunTraces {
    /// Add one sample.
    pub fn push(&mut self, t_s: f64, tau_d: f64, tau: f64, d_hat: f64, td: f64, tau_m: f64) {
        self.t_s.push(t_s);
        self.tau_d_nm.push(tau_d);
        self.tau_nm.push(tau);
        self.d_hat_nm.push(d_hat);
        self.td_nm.push(td);
        self.tau_m_nm.push(tau_m);
    }
}

/// The paper's Figs. 5–8 panel: tau_d dashed, tau solid.
pub fn torque_panel(title: &str, r: &RunTraces) -> Panel {
    Panel::new(title, "time [s]", "joint torque [Nm]")
        .line(Line::new("desired τd", &r.t_s, &r.tau_d_nm, Stroke::Dashed, 0))
        .line(Line::new("measured τ", &r.t_s, &r.tau_nm, Stroke::Solid, 1))
}

/// d_hat against the true disturbance (`truth`: what the dashed line is, e.g. the paper's
/// Td = −ρm, or the input-equivalent disturbance of the plant's truth).
pub fn disturbance_panel(title: &str, truth: &str, r: &RunTraces) -> Panel {
    let mut p = Panel::new(title, "time [s]", "torque [Nm]");
    if r.td_nm.iter().any(|v| v.is_finite()) {
        p = p.line(Line::new(truth, &r.t_s, &r.td_nm, Stroke::Dashed, 0));
    }
    p.line(Line::new("DOB estimate d̂", &r.t_s, &r.d_hat_nm, Stroke::Solid, 2))
}

/// The motor torque command.
pub fn motor_torque_panel(title: &str, r: &RunTraces) -> Panel {
    Panel::new(title, "time [s]", "motor torque τm [Nm]").line(Line::new("τm", &r.t_s, &r.tau_m_nm, Stroke::Solid, 3))
}

/// The samples of a run with t0 <= t <= t1.
pub fn window(r: &RunTraces, t0_s: f64, t1_s: f64) -> RunTraces {
    let keep: Vec<usize> = (0..r.t_s.len()).filter(|&i| r.t_s[i] >= t0_s && r.t_s[i] <= t1_s).collect();
    let pick = |v: &[f64]| keep.iter().map(|&i| v[i]).collect::<Vec<f64>>();
    RunTraces {
        t_s: pick(&r.t_s),
        tau_d_nm: pick(&r.tau_d_nm),
        tau_nm: pick(&r.tau_nm),
        d_hat_nm: pick(&r.d_hat_nm),
        td_nm: pick(&r.td_nm),
        tau_m_nm: pick(&r.tau_m_nm),
    }
}

/// Length of the zoomed panels of [`run_figure`] [s].
pub const ZOOM_S: f64 = 1.0;

/// One run in the paper's layout: the top panel is the paper's figure (whole run, desired dashed,
/// measured solid); below it the first [`ZOOM_S`] seconds of the same, of the DOB estimate against
/// the true disturbance, and of the motor command. (Over a whole run the 10 Hz disturbance is a
/// band; the zoom shows its waveform.)
pub fn run_figure(title: &str, r: &RunTraces) -> Figure {
    let z = window(r, 0.0, ZOOM_S);
    Figure::new(
        title,
        vec![
            torque_panel("joint torque: desired (dashed) and measured (solid)", r),
            torque_panel(&format!("the same, first {ZOOM_S} s"), &z),
            disturbance_panel(
                &format!("true disturbance Td (dashed) and DOB estimate d̂ (solid), first {ZOOM_S} s"),
                "true disturbance Td = −ρm",
                &z,
            ),
            motor_torque_panel(&format!("motor torque command, first {ZOOM_S} s"), &z),
        ],
    )
}

/// One frequency of a Bode plot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodeRow {
    /// Frequency [Hz].
    pub freq_hz: f64,
    /// |Q| [dB].
    pub mag_db: f64,
    /// arg Q [deg].
    pub phase_deg: f64,
    /// |1 − Q| [dB] (the DOB's sensitivity to an input disturbance).
    pub one_minus_mag_db: f64,
}

/// The paper's Fig. 3: |Q|, |1 − Q| and arg Q over a log frequency axis, with the −3 dB point and
/// the disturbance frequency marked.
pub fn bode_figure(title: &str, rows: &[BodeRow], minus_3db_hz: f64, disturbance_hz: f64) -> Figure {
    let f: Vec<f64> = rows.iter().map(|r| r.freq_hz).collect();
    let mag: Vec<f64> = rows.iter().map(|r| r.mag_db).collect();
    let omq: Vec<f64> = rows.iter().map(|r| r.one_minus_mag_db).collect();
    let ph: Vec<f64> = rows.iter().map(|r| r.phase_deg).collect();
    let m3 = format!("−3 dB at {minus_3db_hz:.2} Hz");
    let md = format!("disturbance {disturbance_hz:.2} Hz");
    let mag_panel = Panel::new("magnitude", "frequency [Hz]", "magnitude [dB]")
        .scales(Scale::Log, Scale::Linear)
        .line(Line::new("|Q31|", &f, &mag, Stroke::Solid, 1))
        .line(Line::new("|1 − Q31|", &f, &omq, Stroke::Dashed, 2))
        .y_range(-100.0, 10.0)
        .legend(Legend::LowerRight)
        .marker(minus_3db_hz, &m3, 3)
        .marker(disturbance_hz, &md, 4);
    let phase_panel = Panel::new("phase", "frequency [Hz]", "phase of Q31 [deg]")
        .scales(Scale::Log, Scale::Linear)
        .line(Line::new("arg Q31", &f, &ph, Stroke::Solid, 1))
        .marker(minus_3db_hz, &m3, 3)
        .marker(disturbance_hz, &md, 4);
    Figure::new(title, vec![mag_panel, phase_panel])
}

/// A latency histogram: counts per `bin_us` bin (log counts), and the percentile spectrum
/// (latency against 1/(1 − p) on a log axis, the HdrHistogram plot) — every sample, no filtering.
/// `None` if there are no samples.
pub fn latency_figure(title: &str, latencies_us: &[f64], bin_us: f64) -> Option<Figure> {
    let mut v: Vec<f64> = latencies_us.iter().copied().filter(|x| x.is_finite() && *x >= 0.0).collect();
    if v.is_empty() || bin_us <= 0.0 {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let max = v[v.len() - 1];
    let bins = ((max / bin_us).floor() as usize + 1).min(100_000);
    let mut counts = vec![0u64; bins];
    for &x in &v {
        counts[((x / bin_us) as usize).min(bins - 1)] += 1;
    }
    let (cx, cy): (Vec<f64>, Vec<f64>) =
        counts.iter().enumerate().filter(|(_, c)| **c > 0).map(|(i, c)| ((i as f64 + 0.5) * bin_us, *c as f64)).unzip();
    let n = v.len();
    // Percentile spectrum: the k-th smallest of n is the value at p = k/n, x = 1/(1-p) = n/(n-k).
    // 2000 log-spaced x from 1 to n keep the plot light; the last point is the maximum.
    let steps = 2000usize;
    let mut ks: Vec<usize> = (0..=steps)
        .map(|j| {
            let x = (n as f64).powf(j as f64 / steps as f64);
            ((n as f64 * (1.0 - 1.0 / x)) as usize).min(n - 1)
        })
        .collect();
    ks.dedup();
    let (px, py): (Vec<f64>, Vec<f64>) = ks.iter().map(|&k| (n as f64 / (n - k) as f64, v[k])).unzip();
    let hist = Panel::new(
        &format!("histogram ({n} cycles, {bin_us} µs bins, max {max:.1} µs)"),
        "wake-up latency [µs]",
        "cycles per bin",
    )
    .scales(Scale::Linear, Scale::Log)
    .line(Line::new("cycles", &cx, &cy, Stroke::Bars, 1));
    let spectrum =
        Panel::new("percentile spectrum", "1/(1 − percentile)   (10 = p90, 1000 = p99.9)", "wake-up latency [µs]")
            .scales(Scale::Log, Scale::Linear)
            .line(Line::new("latency at percentile", &px, &py, Stroke::Solid, 2));
    Some(Figure::new(title, vec![hist, spectrum]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_histogram_counts_every_sample_once() {
        let lat: Vec<f64> = (0..1000).map(|i| (i % 50) as f64).collect();
        let f = latency_figure("t", &lat, 10.0).unwrap();
        let counts: f64 = f.panels[0].lines[0].points.iter().map(|p| p.1).sum();
        assert_eq!(counts, 1000.0);
        assert_eq!(f.panels[0].lines[0].points.len(), 5);
        // The spectrum ends at the maximum.
        assert_eq!(f.panels[1].lines[0].points.last().unwrap().1, 49.0);
        assert!(latency_figure("t", &[], 1.0).is_none());
    }

    #[test]
    fn disturbance_panel_omits_an_unknown_truth() {
        let mut r = RunTraces::default();
        r.push(0.0, 1.0, 1.0, 0.5, f64::NAN, 0.1);
        r.push(0.001, 1.0, 1.0, 0.5, f64::NAN, 0.1);
        assert_eq!(disturbance_panel("d", "true", &r).lines.len(), 1);
        r.td_nm[0] = 0.3;
        assert_eq!(disturbance_panel("d", "true", &r).lines.len(), 2);
    }
}
