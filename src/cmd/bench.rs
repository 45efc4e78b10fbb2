//! `flexjoint bench`: latency measurements against the machine's own floor, side by side.
//! `floor` (empty loop), `loop` (the full stack) and `compare` (alternating rounds, ratios).
//! `ipc` and the Criterion micro-benchmarks are issue 8's remaining work.

use super::common_args::ScenarioArgs;
use anyhow::Result;
use clap::{Args, Subcommand};
use flexjoint_common::signals;
use flexjoint_common::timing::{Percentiles, hgrm, percentile_table};
use flexjoint_controller::floor::run_floor;
use std::path::PathBuf;
use std::process::ExitCode;

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// The OS floor: the controller's thread settings and absolute-deadline loop with an empty
    /// cycle on the controller's CPU (a cyclictest equivalent). Prints the wake-up latency table.
    Floor(FloorArgs),
    /// The full stack in real time (`launch`): the controller's wake-up latency, execution time
    /// and the plant's loop delay.
    Loop(LoopArgs),
    /// Floor and loop alternately (A B A B ...) so a noisy machine's drift hits both; per-round and
    /// median ratios loop/floor of wake-up latency p50, p99, p99.9 and max, and missed periods.
    Compare(CompareArgs),
}

/// Arguments of `flexjoint bench loop`.
#[derive(Debug, Args)]
pub struct LoopArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Seconds to run.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// Arguments of `flexjoint bench compare`.
#[derive(Debug, Args)]
pub struct CompareArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Seconds per floor run and per loop run.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Rounds (each: one floor run, then one loop run).
    #[arg(long, default_value_t = 3)]
    rounds: u32,
    /// Print JSON instead of tables.
    #[arg(long)]
    json: bool,
}

/// Wake-up latency figures of one run [ns], and its missed periods.
#[derive(Debug, Clone, Copy, serde::Serialize)]
struct Figures {
    p50_ns: u64,
    p99_ns: u64,
    p999_ns: u64,
    max_ns: u64,
    missed_periods: u64,
    cycles: u64,
}

impl Figures {
    fn from_percentiles(p: &Percentiles, missed: u64) -> Self {
        Self {
            p50_ns: p.p50_ns,
            p99_ns: p.p99_ns,
            p999_ns: p.p999_ns,
            max_ns: p.max_ns,
            missed_periods: missed,
            cycles: p.count,
        }
    }
}

fn check_seconds(s: f64) -> Result<()> {
    if !(s > 0.0 && s <= 86_400.0) {
        return Err(super::UsageError(format!("--seconds must be in (0, 86400], not {s}")).into());
    }
    Ok(())
}

/// One real-time run of the whole stack through `flexjoint launch --json` (a child process).
fn run_loop(scenario: &ScenarioArgs, seconds: f64) -> Result<serde_json::Value> {
    let dir = std::env::temp_dir().join(format!("flexjoint-bench-{}", std::process::id()));
    let instance = format!("bench{}", std::process::id());
    let exe = std::env::current_exe()?;
    let mut cmd = std::process::Command::new(exe);
    cmd.args(["launch", "--json", "--instance", &instance, "--duration", &seconds.to_string()]);
    cmd.arg("--out").arg(&dir);
    if let Some(c) = &scenario.config {
        cmd.arg("--config").arg(c);
    }
    let o = cmd.stderr(std::process::Stdio::null()).output()?;
    let _ = std::fs::remove_dir_all(&dir);
    let report: serde_json::Value = serde_json::from_slice(&o.stdout)
        .map_err(|e| anyhow::anyhow!("bench loop: launch gave no JSON report ({e}); status {:?}", o.status))?;
    if report["ok"] != true {
        anyhow::bail!("bench loop: the stack failed: {}", report["failure"]);
    }
    Ok(report)
}

fn loop_figures(report: &serde_json::Value) -> Figures {
    let w = &report["controller_timing"]["wake_latency"];
    let g = |k: &str| w[k].as_u64().unwrap_or(0);
    Figures {
        p50_ns: g("p50_ns"),
        p99_ns: g("p99_ns"),
        p999_ns: g("p999_ns"),
        max_ns: g("max_ns"),
        missed_periods: report["controller_timing"]["missed_periods"].as_u64().unwrap_or(0),
        cycles: g("count"),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

/// Arguments of `flexjoint bench floor`.
#[derive(Debug, Args)]
pub struct FloorArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Seconds to run.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Also write wake_latency_floor.hgrm and period_floor.hgrm to DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

/// Run it.
pub fn run(c: BenchCommand) -> Result<ExitCode> {
    match c {
        BenchCommand::Floor(a) => {
            let cfg = a.scenario.load()?;
            check_seconds(a.seconds)?;
            signals::install_termination_handler();
            let f = run_floor(&cfg, a.seconds);
            for r in &f.rt.refusals {
                eprintln!("bench floor: WARNING: {r}; this is not the real-time floor");
            }
            if let Some(dir) = &a.out {
                std::fs::create_dir_all(dir)?;
                std::fs::write(dir.join("wake_latency_floor.hgrm"), hgrm(&f.wake_latency))?;
                std::fs::write(dir.join("period_floor.hgrm"), hgrm(&f.period))?;
            }
            if a.json {
                let v = serde_json::json!({
                    "cycles": f.cycles,
                    "missed_periods": f.missed_periods,
                    "wake_latency": Percentiles::of(&f.wake_latency),
                    "period": Percentiles::of(&f.period),
                    "rt": f.rt.to_string(),
                    "rt_refusals": f.rt.refusals,
                });
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                print!("{}", percentile_table(&[("wake-up latency", &f.wake_latency), ("period", &f.period)]));
                println!("floor: {} cycles, {} missed periods; {}", f.cycles, f.missed_periods, f.rt);
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Loop(a) => {
            a.scenario.load()?;
            check_seconds(a.seconds)?;
            let report = run_loop(&a.scenario, a.seconds)?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                super::launch_report::print_timing(&report);
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Compare(a) => {
            let cfg = a.scenario.load()?;
            check_seconds(a.seconds)?;
            if a.rounds == 0 {
                return Err(super::UsageError("--rounds must be >= 1".to_owned()).into());
            }
            signals::install_termination_handler();
            let mut rounds = Vec::new();
            for r in 0..a.rounds {
                // The floor runs in a thread of this process with the controller's settings (pinned,
                // SCHED_FIFO); the stack is then started from the main thread, which keeps its
                // normal scheduling and full affinity mask (children inherit both).
                let floor =
                    std::thread::scope(|s| s.spawn(|| run_floor(&cfg, a.seconds)).join().expect("floor thread"));
                let f = Figures::from_percentiles(&floor.wake(), floor.missed_periods);
                let l = loop_figures(&run_loop(&a.scenario, a.seconds)?);
                let ratio = |x: u64, y: u64| if y > 0 { x as f64 / y as f64 } else { f64::NAN };
                let ratios = [
                    ratio(l.p50_ns, f.p50_ns),
                    ratio(l.p99_ns, f.p99_ns),
                    ratio(l.p999_ns, f.p999_ns),
                    ratio(l.max_ns, f.max_ns),
                ];
                if !a.json {
                    println!(
                        "round {}: floor p50/p99/p99.9/max {:.1}/{:.1}/{:.1}/{:.1} us, missed {} | loop {:.1}/{:.1}/{:.1}/{:.1} us, missed {} | ratio {:.2}/{:.2}/{:.2}/{:.2}",
                        r + 1,
                        f.p50_ns as f64 / 1e3,
                        f.p99_ns as f64 / 1e3,
                        f.p999_ns as f64 / 1e3,
                        f.max_ns as f64 / 1e3,
                        f.missed_periods,
                        l.p50_ns as f64 / 1e3,
                        l.p99_ns as f64 / 1e3,
                        l.p999_ns as f64 / 1e3,
                        l.max_ns as f64 / 1e3,
                        l.missed_periods,
                        ratios[0],
                        ratios[1],
                        ratios[2],
                        ratios[3]
                    );
                }
                rounds.push((f, l, ratios));
                if signals::termination_requested().is_some() {
                    break;
                }
            }
            let med = |i: usize| median(rounds.iter().map(|r| r.2[i]).collect());
            let medians = [med(0), med(1), med(2), med(3)];
            if a.json {
                let v = serde_json::json!({
                    "seconds_per_run": a.seconds,
                    "rounds": rounds.iter().map(|(f, l, r)| serde_json::json!({
                        "floor": f, "loop": l,
                        "ratio": {"p50": r[0], "p99": r[1], "p999": r[2], "max": r[3]},
                    })).collect::<Vec<_>>(),
                    "median_ratio": {"p50": medians[0], "p99": medians[1], "p999": medians[2], "max": medians[3]},
                });
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                println!(
                    "median ratio loop/floor over {} rounds: p50 {:.2}, p99 {:.2}, p99.9 {:.2}, max {:.2}",
                    rounds.len(),
                    medians[0],
                    medians[1],
                    medians[2],
                    medians[3]
                );
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
