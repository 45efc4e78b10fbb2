//! `flexjoint bench lockstep`: how fast the lockstep stack runs a config, and where the time goes.
//!
//! Three measurements of the same config, `--rounds` times each, alternating:
//! - `launch --lockstep` of `--seconds` of simulated time (the three processes over iceoryx2, the
//!   MCAP written);
//! - the same launch of one period's worth (its fixed cost: processes started, the file finished,
//!   the verdict's reference run), subtracted from the first;
//! - `simulate` of `--seconds` in process (the same plant and controller, no hand-off): the work.
//!
//! Per period: launch's time less its fixed cost is the lockstep period; simulate's is the compute
//! (plant + controller); the difference is the hand-off (IPC, wake-ups, the logger's share of the
//! two CPUs). Speeds are simulated seconds per wall second.

use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::PathBuf;
use std::process::{Command, ExitCode, Stdio};
use std::time::Instant;

/// Arguments of `flexjoint bench lockstep`.
#[derive(Debug, Args)]
pub struct LockstepArgs {
    /// The config to run [default: the paper's joint].
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Simulated seconds per run [default: the config's scenario.duration_s].
    #[arg(long, value_name = "S")]
    seconds: Option<f64>,
    /// Rounds (each: the launch, its fixed cost, simulate).
    #[arg(long, default_value_t = 3)]
    rounds: u32,
}

/// Wall seconds of `flexjoint ARGS` (stdout and stderr discarded); fails if it fails.
fn timed(args: &[String]) -> Result<f64> {
    let exe = std::env::current_exe().context("cannot find the flexjoint executable")?;
    let t = Instant::now();
    let st = Command::new(exe)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .with_context(|| format!("cannot run flexjoint {}", args.join(" ")))?;
    let wall = t.elapsed().as_secs_f64();
    if !st.success() {
        bail!("flexjoint {} failed ({st}): run it by hand to see why", args.join(" "));
    }
    Ok(wall)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Run it.
pub fn run(a: LockstepArgs) -> Result<ExitCode> {
    let cfg = flexjoint_common::config::Config::load(a.config.as_deref())?;
    let seconds = a.seconds.unwrap_or(cfg.scenario.duration_s);
    let period = cfg.timing.period_s;
    if !(seconds >= 10.0 * period && seconds <= 3600.0) || a.rounds == 0 {
        return Err(super::UsageError(format!(
            "--seconds must be 10 periods ..= 3600 s (not {seconds}) and --rounds at least 1"
        ))
        .into());
    }
    let periods = (seconds / period).round();
    let work = std::env::temp_dir().join(format!("flexjoint-bench-lockstep-{}", std::process::id()));
    let config: Vec<String> = a.config.iter().flat_map(|c| ["--config".to_owned(), c.display().to_string()]).collect();
    let (mut launch, mut fixed, mut simulate) = (Vec::new(), Vec::new(), Vec::new());
    outln!(
        "round  launch {seconds} s [s]  launch 1 period [s]  simulate {seconds} s [s]   (lockstep, {} periods)",
        periods
    );
    for r in 0..a.rounds {
        let run = |d: f64, tag: &str| -> Result<f64> {
            let dir = work.join(format!("{r}-{tag}"));
            let instance = format!("bls{}{r}{tag}", std::process::id());
            let mut args: Vec<String> = ["launch", "--lockstep", "--instance", &instance, "--duration", &d.to_string()]
                .map(String::from)
                .to_vec();
            args.extend(["--out".to_owned(), dir.display().to_string()]);
            args.extend(config.iter().cloned());
            let t = timed(&args);
            let _ = std::fs::remove_dir_all(&dir);
            t
        };
        let l = run(seconds, "run")?;
        let f = run(period, "fixed")?;
        let mut sim: Vec<String> = vec!["simulate".to_owned(), "--duration".to_owned(), seconds.to_string()];
        sim.extend(config.iter().cloned());
        let s = timed(&sim)?;
        outln!("{:>5}  {l:>17.3}  {f:>19.3}  {s:>19.3}", r + 1);
        launch.push(l);
        fixed.push(f);
        simulate.push(s);
    }
    let _ = std::fs::remove_dir_all(&work);
    let (l, f, s) = (median(launch), median(fixed), median(simulate));
    let lockstep_s = (l - f).max(1e-9);
    let per = |x: f64| x / periods * 1e6;
    outln!(
        "medians: lockstep {:.1} us a period ({:.0}x real time, start and finish apart: {f:.2} s), simulate {:.1} us ({:.0}x): hand-off {:.1} us a period ({:.0} % of the lockstep period)",
        per(lockstep_s),
        seconds / lockstep_s,
        per(s),
        seconds / s,
        per(lockstep_s - s),
        100.0 * (lockstep_s - s) / lockstep_s
    );
    Ok(ExitCode::SUCCESS)
}
