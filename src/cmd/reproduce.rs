//! `flexjoint reproduce`: the paper's simulation section, regenerated.
//!
//! For each config (by default the Table 1 defaults and the built-in `config/sea.toml`) it runs the
//! paper's four cases — step and tracking, PD and PD+DOB — plus PD+DOB+FF, with `flexjoint
//! simulate` (the in-process lockstep run, tested bit for bit equal to the three-process lockstep
//! stack), draws each in the layout of Figs. 5–8, draws Fig. 3 (the Q31 Bode plot), and writes a
//! Markdown table of the metrics and of `flexjoint analyze`'s margins.

use anyhow::{Context, Result};
use clap::Args;
use flexjoint_common::config::{Config, ControlMode, DisturbancePlacement, Reference};
use flexjoint_controller::QFilter;
use flexjoint_plots::figures::{BodeRow, RunTraces, bode_figure, run_figure};
use flexjoint_sim::analysis::analyze;
use flexjoint_sim::{SimResult, simulate};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `config/sea.toml`, compiled in so `reproduce` works from any directory.
const SEA_TOML: &str = include_str!("../../config/sea.toml");

/// Arguments of `flexjoint reproduce`.
#[derive(Debug, Args)]
pub struct ReproduceArgs {
    /// Config file to reproduce (repeatable) [default: the Table 1 defaults, named `paper`, and
    /// the built-in config/sea.toml, named `sea`]. A file's outputs are named by its file stem.
    #[arg(long, value_name = "FILE")]
    config: Vec<PathBuf>,
    /// Directory for the figures and the table (created; existing files are overwritten).
    #[arg(long, value_name = "DIR", default_value = "reproduction")]
    out: PathBuf,
    /// Run length of every case in seconds [default: from the config, 10].
    #[arg(long, value_name = "S", allow_hyphen_values = true)]
    duration: Option<f64>,
}

/// One case: file name, reference, mode, caption.
struct Case {
    file: &'static str,
    reference: Reference,
    mode: ControlMode,
    caption: &'static str,
}

const CASES: [Case; 6] = [
    Case { file: "fig5_step_pd", reference: Reference::Step, mode: ControlMode::Pd, caption: "Fig. 5: step, PD" },
    Case {
        file: "fig6_step_pd_dob",
        reference: Reference::Step,
        mode: ControlMode::PdDob,
        caption: "Fig. 6: step, PD + DOB",
    },
    Case {
        file: "step_pd_dob_ff",
        reference: Reference::Step,
        mode: ControlMode::PdDobFf,
        caption: "step, PD + DOB + feedforward (not in the paper)",
    },
    Case {
        file: "fig7_tracking_pd",
        reference: Reference::Tracking,
        mode: ControlMode::Pd,
        caption: "Fig. 7: tracking τd = 2 sin 2t, PD",
    },
    Case {
        file: "fig8_tracking_pd_dob",
        reference: Reference::Tracking,
        mode: ControlMode::PdDob,
        caption: "Fig. 8: tracking τd = 2 sin 2t, PD + DOB",
    },
    Case {
        file: "tracking_pd_dob_ff",
        reference: Reference::Tracking,
        mode: ControlMode::PdDobFf,
        caption: "tracking, PD + DOB + feedforward (not in the paper)",
    },
];

/// The traces of a simulated run, for the figures.
pub fn traces_of(r: &SimResult) -> RunTraces {
    let mut t = RunTraces::default();
    for row in r.trace.rows(0) {
        // The DOB estimates Fig. 2's input disturbance Td = -rho_m (docs/PHYSICS.md §2).
        t.push(row.t_s, row.tau_d, row.tau, row.d_hat, -row.rho_m, row.tau_m);
    }
    t
}

fn configs(a: &ReproduceArgs) -> Result<Vec<(String, Config)>> {
    let mut out = Vec::new();
    if a.config.is_empty() {
        out.push(("paper".to_owned(), Config::default()));
        out.push(("sea".to_owned(), Config::from_toml_str(SEA_TOML, "config/sea.toml (built in)")?));
    }
    for path in &a.config {
        let name = path.file_stem().map_or("config".to_owned(), |s| s.to_string_lossy().into_owned());
        anyhow::ensure!(
            !out.iter().any(|(n, _)| *n == name),
            "two configs named {name:?}: their outputs would overwrite each other"
        );
        out.push((name, Config::from_file(path)?));
    }
    if let Some(d) = a.duration {
        for (_, c) in &mut out {
            c.scenario.duration_s = d;
            c.validate()?;
        }
    }
    Ok(out)
}

fn opt(v: Option<f64>) -> String {
    v.map_or("–".to_owned(), |x| format!("{x:.4}"))
}

fn describe(cfg: &Config) -> String {
    format!(
        "ks = {} Nm/rad, Kp = {}, Kd = {} s, fc = {} s, disturbance {} sin({:.1} t) ({}), T = {} ms",
        cfg.joint.stiffness_nm_per_rad,
        cfg.controller.kp,
        cfg.controller.kd_s,
        cfg.controller.q_filter_time_constant_s,
        cfg.disturbance.amplitude,
        cfg.disturbance.frequency_rad_per_s,
        match cfg.disturbance.placement {
            DisturbancePlacement::Motor => "motor placement, Nm",
            DisturbancePlacement::Lumped => "lumped placement, Nm/s²",
        },
        cfg.timing.period_s * 1e3
    )
}

/// Run it.
pub fn run(a: ReproduceArgs) -> Result<ExitCode> {
    let configs = configs(&a)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut table = String::from("# flexjoint reproduce: metrics\n\n");
    let _ = writeln!(
        table,
        "Metrics over 0.5 s <= t < end (definitions: common/src/metrics.rs); `flexjoint simulate`, lockstep, deterministic.\n"
    );
    let mut stopped = Vec::new();
    for (name, base) in &configs {
        let dir = a.out.join(name);
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        outln!("== {name}: {}", describe(base));
        let _ = writeln!(table, "## {name}\n\n{}\n", describe(base));
        let _ = writeln!(
            table,
            "| case | mode | rms_e [Nm] | max_abs_e [Nm] | ss_err [Nm] | tone_amp [Nm] | rms_tau_m [Nm] | max_abs_tau_m [Nm] | figure |"
        );
        let _ = writeln!(table, "|---|---|---:|---:|---:|---:|---:|---:|---|");
        write_bode(base, &dir.join("fig3_q31_bode.png"), name)?;
        for case in &CASES {
            let mut cfg = base.clone();
            cfg.scenario.reference = case.reference;
            cfg.controller.mode = case.mode;
            let result = simulate(&cfg)?;
            let png = dir.join(format!("{}.png", case.file));
            let title = format!("{name}: {}", case.caption);
            run_figure(&title, &traces_of(&result)).render_png(&png)?;
            let m = &result.metrics;
            let fig = if let Some(stop) = &result.safety_stop {
                stopped.push(format!("{name} {}: {stop}", case.file));
                format!("{}.png (SAFETY STOP: {stop})", case.file)
            } else {
                format!("{}.png", case.file)
            };
            let _ = writeln!(
                table,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {fig} |",
                case.reference.as_str(),
                case.mode,
                opt(m.rms_e),
                opt(m.max_abs_e),
                opt(m.ss_err),
                opt(m.tone_amp),
                opt(m.rms_tau_m),
                opt(m.max_abs_tau_m)
            );
            outln!(
                "  {:<22} {:<9} rms_e {} Nm, tone_amp {} Nm, ss_err {} Nm -> {}",
                case.file,
                case.mode.as_str(),
                opt(m.rms_e),
                opt(m.tone_amp),
                opt(m.ss_err),
                png.display()
            );
        }
        let _ = writeln!(
            table,
            "\nSampled-data loop at q = 0 (`flexjoint analyze`; pd+dob+ff has the loop of pd+dob):\n\n| mode | torque loop | gain margin [dB] | phase margin [deg] | crossover [Hz] | delay margin [µs] | link-pendulum swing per 10 s |\n|---|---|---:|---:|---:|---:|---:|"
        );
        for mode in [ControlMode::Pd, ControlMode::PdDob] {
            let x = analyze(base, mode)?;
            let growth = x.pendulum_radius.map(|r| r.powf(10.0 / base.timing.period_s));
            let f = |v: Option<f64>, d: usize| v.map_or("–".to_owned(), |x| format!("{x:.d$}"));
            let _ = writeln!(
                table,
                "| {mode} | {} | {} | {} | {} | {} | {} |",
                if x.stable { "stable" } else { "UNSTABLE" },
                f(x.gain_margin_db, 1),
                f(x.phase_margin_deg, 1),
                f(x.crossover_hz, 1),
                f(x.delay_margin_s.map(|d| d * 1e6), 0),
                growth.map_or("–".to_owned(), |g| format!("×{g:.3}"))
            );
        }
        let _ = writeln!(table);
    }
    let table_path = a.out.join("metrics.md");
    std::fs::write(&table_path, &table).with_context(|| format!("cannot write {}", table_path.display()))?;
    outln!("table: {}", table_path.display());
    if stopped.is_empty() {
        Ok(ExitCode::SUCCESS)
    } else {
        for s in &stopped {
            errln!("reproduce: a case ended in a safety stop: {s}");
        }
        Ok(ExitCode::from(1))
    }
}

fn write_bode(cfg: &Config, path: &Path, name: &str) -> Result<()> {
    let fc = cfg.controller.q_filter_time_constant_s;
    let q = QFilter::q31(fc);
    let rows: Vec<BodeRow> = q
        .bode(0.1, 1000.0, 400)
        .iter()
        .map(|p| BodeRow {
            freq_hz: p.freq_hz,
            mag_db: p.q_mag_db,
            phase_deg: p.q_phase_deg,
            one_minus_mag_db: p.one_minus_q_mag_db,
        })
        .collect();
    let f_dist = cfg.disturbance.frequency_rad_per_s / std::f64::consts::TAU;
    let title = format!("{name}: Fig. 3, Bode plot of Q31(s) = (3 fc s + 1)/(fc s + 1)³, fc = {fc} s");
    bode_figure(&title, &rows, q.minus_3db_hz(), f_dist).render_png(path)?;
    Ok(())
}
