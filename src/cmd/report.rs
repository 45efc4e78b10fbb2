//! `flexjoint report RUN`: what a recorded run contains, from its MCAP file alone.

use anyhow::Result;
use clap::Args;
use flexjoint_logger::reader::read_run;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `flexjoint report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The run's MCAP file, or its run directory.
    run: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

/// Run it.
pub fn run(a: ReportArgs) -> Result<ExitCode> {
    let r = read_run(&a.run)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(ExitCode::SUCCESS);
    }
    let mut s = format!("== {}\n", r.path);
    for (topic, c) in &r.channels {
        s += &format!(
            "{topic:<20} {:>8} messages, {} lost, seq {}..{}\n",
            c.messages,
            c.gaps,
            c.first_seq.map_or("-".to_owned(), |v| v.to_string()),
            c.last_seq.map_or("-".to_owned(), |v| v.to_string())
        );
    }
    let m = &r.metrics;
    let f = |v: Option<f64>| v.map_or("-".to_owned(), |x| format!("{x:.4}"));
    s += &format!(
        "tracking over 0.5 s <= t < end ({} samples): rms_e {} Nm, max_abs_e {} Nm, ss_err {} Nm, tone_amp {} Nm, rms_tau_m {} Nm, max_abs_tau_m {} Nm\n",
        m.samples,
        f(m.rms_e),
        f(m.max_abs_e),
        f(m.ss_err),
        f(m.tone_amp),
        f(m.rms_tau_m),
        f(m.max_abs_tau_m)
    );
    if let Some(c) = &r.controller_report {
        if c["mode"] == "real-time" {
            s += &super::launch_report::timing_table(c, r.plant_report.as_ref());
        }
        s += &format!(
            "controller: {} cycles, missed periods {}, overruns {}; real-time settings: {}\n",
            c["cycles"], c["missed_periods"], c["overruns"], c["rt"]
        );
    }
    if let Some(rt) = r.metadata.get("host") {
        s += &format!(
            "host: {} ({}), kernel {}\n",
            rt.get("hostname").map_or("?", |v| v),
            rt.get("cpu_model").map_or("?", |v| v),
            rt.get("kernel").map_or("?", |v| v)
        );
    }
    s += &format!("attachments: {}\n", r.attachments.join(", "));
    print!("{s}");
    Ok(ExitCode::SUCCESS)
}
