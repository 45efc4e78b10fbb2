//! `flexjoint bode`: the Q31 filter's frequency response (the paper's Fig. 3).

use anyhow::Result;
use clap::Args;
use flexjoint_common::config::Config;
use flexjoint_controller::QFilter;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `flexjoint bode`.
#[derive(Debug, Args)]
pub struct BodeArgs {
    /// TOML config file (its `controller.q_filter_time_constant_s` is used).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Lowest frequency [Hz].
    #[arg(long, default_value_t = 0.1)]
    f_min: f64,
    /// Highest frequency [Hz].
    #[arg(long, default_value_t = 1000.0)]
    f_max: f64,
    /// Number of log-spaced frequencies.
    #[arg(long, default_value_t = 41)]
    points: usize,
    /// Also write the data as CSV to FILE.
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
}

/// Run it.
pub fn run(a: BodeArgs) -> Result<ExitCode> {
    let cfg = Config::load(a.config.as_deref())?;
    anyhow::ensure!(
        a.f_min > 0.0 && a.f_max > a.f_min && a.points >= 2,
        "need 0 < --f-min < --f-max and --points >= 2"
    );
    let fc = cfg.controller.q_filter_time_constant_s;
    let q = QFilter::q31(fc);
    let data = q.bode(a.f_min, a.f_max, a.points);
    let (peak_hz, peak) = q.peak();
    let f_dist = cfg.disturbance.frequency_rad_per_s / std::f64::consts::TAU;
    let at_dist = q.response(cfg.disturbance.frequency_rad_per_s);
    outln!("Q31(s) = (3 fc s + 1) / (fc s + 1)^3, fc = {fc} s");
    outln!("-3 dB at {:.3} Hz; peak {:.3} dB at {:.3} Hz", q.minus_3db_hz(), 20.0 * peak.log10(), peak_hz);
    outln!(
        "at the disturbance frequency {:.3} Hz: |Q| = {:.4}, |1 - Q| = {:.4} (the DOB attenuates it {:.2}x)",
        f_dist,
        at_dist.norm(),
        (1.0 - at_dist).norm(),
        1.0 / (1.0 - at_dist).norm()
    );
    outln!("{:>12} {:>10} {:>11} {:>12}", "freq_hz", "|Q|_db", "phase_deg", "|1-Q|_db");
    for p in &data {
        outln!("{:>12.4} {:>10.3} {:>11.2} {:>12.3}", p.freq_hz, p.q_mag_db, p.q_phase_deg, p.one_minus_q_mag_db);
    }
    if let Some(path) = a.csv {
        super::write_csv(&path, &data)?;
    }
    Ok(ExitCode::SUCCESS)
}
