//! `flexjoint analyze`: margins of the sampled-data torque loop (see `flexjoint_sim::analysis`).

use super::common_args::ScenarioArgs;
use anyhow::Result;
use clap::Args;
use flexjoint_common::config::ControlMode;
use flexjoint_sim::analysis::{LoopAnalysis, analyze};
use std::process::ExitCode;

/// Arguments of `flexjoint analyze`.
#[derive(Debug, Args)]
pub struct AnalyzeArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_owned(), |x| format!("{x:.digits$}"))
}

fn json(a: &LoopAnalysis, period_s: f64) -> serde_json::Value {
    serde_json::json!({
        "mode": a.mode.as_str(),
        "stable": a.stable,
        "torque_loop_radius": a.torque_loop_radius,
        "pendulum_radius": a.pendulum_radius,
        "pendulum_growth_per_10s": a.pendulum_radius.map(|r| r.powf(10.0 / period_s)),
        "gain_margin_db": a.gain_margin_db,
        "phase_margin_deg": a.phase_margin_deg,
        "crossover_hz": a.crossover_hz,
        "delay_margin_us": a.delay_margin_s.map(|d| d * 1e6),
        "poles": a.poles.iter().map(|p| [p.re, p.im]).collect::<Vec<_>>(),
    })
}

/// Run it: both modes with a DOB difference (pd, pd+dob), or the one given with `--mode`.
pub fn run(a: AnalyzeArgs) -> Result<ExitCode> {
    let cfg = a.scenario.load_one_joint()?;
    let modes = match a.scenario.mode {
        Some(_) => vec![cfg.controller.mode],
        None => vec![ControlMode::Pd, ControlMode::PdDob],
    };
    let t = cfg.timing.period_s;
    let mut out = Vec::new();
    for m in modes {
        out.push(analyze(&cfg, m)?);
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&out.iter().map(|x| json(x, t)).collect::<Vec<_>>())?);
        return Ok(ExitCode::SUCCESS);
    }
    outln!(
        "sampled-data loop linearised at q = 0: Kp = {}, Kd = {} s, T = {} s, Jln = {} kg m^2 (pd+dob+ff has the loop of pd+dob)",
        cfg.controller.kp,
        cfg.controller.kd_s,
        t,
        cfg.controller.nominal_link_inertia_kgm2
    );
    for x in &out {
        outln!("== {}", x.mode);
        outln!(
            "  torque loop: {} (largest |pole| {:.6})",
            if x.stable { "stable" } else { "UNSTABLE" },
            x.torque_loop_radius
        );
        if let Some(r) = x.pendulum_radius {
            let g = r.powf(10.0 / t);
            outln!(
                "  link-pendulum pair: |pole| {r:.8} -> swing x{g:.3} per 10 s ({})",
                if r < 1.0 { "decays" } else { "grows: add link damping, see docs/PHYSICS.md §7" }
            );
        }
        outln!(
            "  gain margin {} dB, phase margin {} deg at {} Hz",
            opt(x.gain_margin_db, 1),
            opt(x.phase_margin_deg, 1),
            opt(x.crossover_hz, 1)
        );
        outln!(
            "  delay margin: {} us of loop delay (sensor stamp -> command applied) before the torque loop goes unstable",
            opt(x.delay_margin_s.map(|d| d * 1e6), 0)
        );
    }
    Ok(ExitCode::SUCCESS)
}
