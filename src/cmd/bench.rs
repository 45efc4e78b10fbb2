//! `flexjoint bench`: latency measurements against the machine's own floor, side by side.
//! `floor` (empty loop), `loop` (the full stack), `compare` (alternating rounds, ratios) and `ipc`
//! (the round trip over iceoryx2, stack vs bare). The Criterion micro-benchmarks are `cargo bench`.

use super::common_args::ScenarioArgs;
use super::launch_report::LaunchReport;
use anyhow::Result;
use clap::{Args, Subcommand};
use flexjoint_bench::background::Background;
use flexjoint_bench::cyclictest::{self, CyclictestSettings};
use flexjoint_bench::floor::run_floor;
use flexjoint_bench::ipc::{IpcRun, Variant, Wake, run_initiator, run_responder};
use flexjoint_common::signals;
use flexjoint_common::timing::{Percentiles, hgrm, new_histogram, percentile_table};
use flexjoint_ipc::services::Instance;
use hdrhistogram::Histogram;
use std::path::PathBuf;
use std::process::ExitCode;

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// The OS floor: the controller's thread settings and absolute-deadline loop with an empty
    /// cycle on the controller's CPU (a cyclictest equivalent). Prints the wake-up latency table.
    Floor(FloorArgs),
    /// The full stack in real time (`launch`): the controller's wake-up latency, execution time
    /// and the plant's loop delay. An `[arm]` config runs the arm's stack (give it one that holds
    /// the arm for the whole run: the Panda preset's torque step lets the floating arm reach a
    /// joint limit ~0.4 s after it, which ends the run in a safety stop).
    Loop(LoopArgs),
    /// A reference (real cyclictest by default, or the home-made floor) and a subject (the full
    /// stack by default, or the floor) alternately, A B A B ..., so a noisy machine's drift hits
    /// both; per-round and median ratios subject/reference of wake-up latency p50, p99, p99.9 and
    /// max, and missed periods.
    Compare(CompareArgs),
    /// The sensor -> controller -> command round trip between two processes over iceoryx2: the
    /// stack's ports, QoS, payloads and control cycle vs a bare ping-pong of the same payload
    /// sizes, each with event wake-ups and with bounded busy polling; stack/bare ratios.
    Ipc(IpcArgs),
    /// The lockstep stack's speed for a config: `launch --lockstep` against its fixed cost and
    /// against `simulate` (the same work in one process), alternately; per period: the lockstep
    /// period, the compute and the hand-off (BENCHMARKS.md).
    Lockstep(super::bench_lockstep::LockstepArgs),
    /// The responder process of `bench ipc` (started by it).
    #[command(hide = true)]
    IpcPeer(IpcPeerArgs),
}

/// A `bench ipc` variant, as a CLI value.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum VariantArg {
    /// The stack's configuration.
    Stack,
    /// Bare iceoryx2 ping-pong.
    Bare,
}

/// A `bench ipc` wake mode, as a CLI value.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum WakeArg {
    /// Block on the iceoryx2 listener's descriptor.
    Event,
    /// Bounded busy poll.
    Poll,
}

impl From<VariantArg> for Variant {
    fn from(v: VariantArg) -> Self {
        match v {
            VariantArg::Stack => Variant::Stack,
            VariantArg::Bare => Variant::Bare,
        }
    }
}

impl From<WakeArg> for Wake {
    fn from(w: WakeArg) -> Self {
        match w {
            WakeArg::Event => Wake::Event,
            WakeArg::Poll => Wake::Poll,
        }
    }
}

/// Arguments of `flexjoint bench ipc`.
#[derive(Debug, Args)]
pub struct IpcArgs {
    #[command(flatten)]
    run: RunArgs,
    /// Rounds per wake mode (each: one stack run, then one bare run).
    #[arg(long, default_value_t = 2)]
    rounds: u32,
    /// Only this wake mode [default: both].
    #[arg(long, value_enum)]
    wake: Option<WakeArg>,
}

/// Arguments of the hidden `flexjoint bench ipc-peer`.
#[derive(Debug, Args)]
pub struct IpcPeerArgs {
    /// TOML config file.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Instance (namespace) of this run.
    #[arg(long)]
    instance: String,
    /// Variant.
    #[arg(long, value_enum)]
    variant: VariantArg,
    /// Wake mode.
    #[arg(long, value_enum)]
    wake: WakeArg,
}

/// What every timed benchmark takes: the config (and its overrides), how long, and the output form.
#[derive(Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Seconds per run.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Print JSON instead of tables.
    #[arg(long)]
    json: bool,
}

impl RunArgs {
    /// The config, with `--seconds` checked (both are usage errors before anything runs),
    /// checked as `launch` checks it (an `[arm]` against its URDF): every benchmark runs any
    /// config's stack (its joints' samples and control law, or just its controller's period and
    /// priority).
    fn load(&self) -> Result<flexjoint_common::config::Config> {
        let cfg = self.scenario.load_stack()?;
        self.check_seconds()?;
        Ok(cfg)
    }

    fn check_seconds(&self) -> Result<()> {
        if !(self.seconds > 0.0 && self.seconds <= 86_400.0) {
            return Err(super::UsageError(format!("--seconds must be in (0, 86400], not {}", self.seconds)).into());
        }
        Ok(())
    }
}

/// Arguments of `flexjoint bench loop`.
#[derive(Debug, Args)]
pub struct LoopArgs {
    #[command(flatten)]
    run: RunArgs,
}

/// Arguments of `flexjoint bench compare`.
#[derive(Debug, Args)]
pub struct CompareArgs {
    #[command(flatten)]
    run: RunArgs,
    /// Rounds (each: one floor run, then one loop run).
    #[arg(long, default_value_t = 3)]
    rounds: u32,
    /// Keep the controller's CPU from idling: a SCHED_IDLE spinner on it during every run (on a VM
    /// this removes the halt exit from each wake-up; it never delays the SCHED_FIFO controller).
    #[arg(long)]
    keep_awake: bool,
    /// Run a memory-streaming load on the plant's CPU during every run (behaviour next to a busy
    /// neighbour; the plant then shares its CPU with it).
    #[arg(long)]
    load: bool,
    /// The yardstick: real cyclictest (package `rt-tests`) with the controller's CPU, priority,
    /// interval, memory locking and CPU latency request, or the home-made `bench floor`.
    #[arg(long, value_enum, default_value = "cyclictest")]
    reference: Measured,
    /// What is measured against it: the full stack (`loop`), or the home-made floor itself (to
    /// check that it agrees with cyclictest).
    #[arg(long, value_enum, default_value = "loop")]
    subject: Measured,
}

/// Wake-up latency figures of one run [ns], and its missed periods (None: cyclictest, which does
/// not count them).
#[derive(Debug, Clone, Copy, serde::Serialize)]
struct Figures {
    p50_ns: u64,
    p99_ns: u64,
    p999_ns: u64,
    p9999_ns: u64,
    max_ns: u64,
    missed_periods: Option<u64>,
    cycles: u64,
    /// The stack only: execution time p99.9 [ns].
    exec_p999_ns: Option<u64>,
    /// The stack only: loop delay (sensor stamp -> command applied) p99.9 [ns].
    loop_delay_p999_ns: Option<u64>,
}

impl Figures {
    /// "p50/p99/p99.9/p99.99/max us, missed N".
    fn line(&self) -> String {
        let us = |ns: u64| ns as f64 / 1e3;
        let mut extra = self.missed_periods.map_or(String::new(), |m| format!(", missed {m}"));
        if let (Some(x), Some(d)) = (self.exec_p999_ns, self.loop_delay_p999_ns) {
            extra += &format!(", exec p99.9 {:.1} us, loop delay p99.9 {:.1} us", us(x), us(d));
        }
        format!(
            "{:.1}/{:.1}/{:.1}/{:.1}/{:.1} us{extra}",
            us(self.p50_ns),
            us(self.p99_ns),
            us(self.p999_ns),
            us(self.p9999_ns),
            us(self.max_ns)
        )
    }

    fn from_percentiles(p: &Percentiles, missed: Option<u64>) -> Self {
        Self {
            p50_ns: p.p50_ns,
            p99_ns: p.p99_ns,
            p999_ns: p.p999_ns,
            p9999_ns: p.p9999_ns,
            max_ns: p.max_ns,
            missed_periods: missed,
            cycles: p.count,
            exec_p999_ns: None,
            loop_delay_p999_ns: None,
        }
    }
}

/// One real-time run of the whole stack through `flexjoint launch --json` (a child process).
fn run_loop(scenario: &ScenarioArgs, seconds: f64) -> Result<LaunchReport> {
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
    let report: LaunchReport = serde_json::from_slice(&o.stdout)
        .map_err(|e| anyhow::anyhow!("bench loop: launch gave no valid JSON report ({e}); status {:?}", o.status))?;
    if !report.ok {
        anyhow::bail!("bench loop: the stack failed: {}", report.failure.as_deref().unwrap_or("(no reason given)"));
    }
    Ok(report)
}

/// The wake-up figures of a `launch --json` report, plus the execution time and loop delay.
fn loop_figures(report: &LaunchReport) -> Result<Figures> {
    let c = report
        .controller_timing
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("bench loop: launch's report has no controller_timing"))?;
    let p = report
        .plant_timing
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("bench loop: launch's report has no plant_timing"))?;
    let mut f = Figures::from_percentiles(&c.wake_latency, Some(c.missed_periods));
    f.exec_p999_ns = Some(c.exec.p999_ns);
    f.loop_delay_p999_ns = Some(p.loop_delay.p999_ns);
    Ok(f)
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
    run: RunArgs,
    /// Also write wake_latency_floor.hgrm and period_floor.hgrm to DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

/// One `bench ipc` run: the responder as a child process, the initiator in a thread of this one
/// (pinned and SCHED_FIFO; the main thread keeps its normal settings for the next child).
fn ipc_run(
    a: &IpcArgs,
    cfg: &flexjoint_common::config::Config,
    variant: Variant,
    wake: Wake,
    n: u32,
) -> Result<IpcRun> {
    let name = format!("ipc{}n{n}", std::process::id());
    let instance = Instance::new(&name)?;
    let mut cmd = std::process::Command::new(std::env::current_exe()?);
    cmd.args(["bench", "ipc-peer", "--instance", &name, "--variant", variant.as_str(), "--wake", wake.as_str()]);
    if let Some(c) = &a.run.scenario.config {
        cmd.arg("--config").arg(c);
    }
    let mut child = cmd.spawn()?;
    let rounds = (a.run.seconds / cfg.timing.period_s).round() as u64;
    let run = std::thread::scope(|s| {
        s.spawn(|| run_initiator(cfg, &instance, variant, wake, rounds)).join().expect("initiator thread")
    });
    let status = child.wait()?;
    let _ = instance.remove_leftovers();
    let run = run?;
    anyhow::ensure!(status.success(), "bench ipc: the responder process failed ({status})");
    for r in &run.rt.refusals {
        errln!("bench ipc: WARNING: initiator: {r}; these are not real-time figures");
    }
    Ok(run)
}

fn run_ipc(a: IpcArgs) -> Result<ExitCode> {
    let cfg = a.run.load()?;
    if a.rounds == 0 {
        return Err(super::UsageError("--rounds must be >= 1".to_owned()).into());
    }
    signals::install_termination_handler();
    let wakes = match a.wake {
        Some(w) => vec![Wake::from(w)],
        None => vec![Wake::Event, Wake::Poll],
    };
    let mut n = 0;
    let mut out = Vec::new();
    for wake in wakes {
        let mut merged = [new_histogram(), new_histogram()];
        let (mut stale, mut lost) = (0u64, 0u64);
        for r in 0..a.rounds {
            for (i, variant) in [Variant::Stack, Variant::Bare].into_iter().enumerate() {
                let run = ipc_run(&a, &cfg, variant, wake, n)?;
                n += 1;
                stale += run.stale;
                lost += run.lost;
                merged[i].add(&run.round_trip).map_err(|e| anyhow::anyhow!("histogram: {e}"))?;
                if !a.run.json {
                    let p = Percentiles::of(&run.round_trip);
                    outln!(
                        "{} round {}: {:<5} p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us ({} round trips, {} lost, {} stale)",
                        wake.as_str(),
                        r + 1,
                        variant.as_str(),
                        p.p50_ns as f64 / 1e3,
                        p.p99_ns as f64 / 1e3,
                        p.p999_ns as f64 / 1e3,
                        p.max_ns as f64 / 1e3,
                        p.count,
                        run.lost,
                        run.stale
                    );
                }
                if signals::termination_requested().is_some() {
                    break;
                }
            }
        }
        out.push((wake, merged, stale, lost));
    }
    let ratio = |x: u64, y: u64| if y > 0 { x as f64 / y as f64 } else { f64::NAN };
    if a.run.json {
        let v: Vec<serde_json::Value> = out
            .iter()
            .map(|(wake, m, stale, lost)| {
                let (s, b) = (Percentiles::of(&m[0]), Percentiles::of(&m[1]));
                serde_json::json!({
                    "wake": wake.as_str(), "stack": s, "bare": b,
                    "ratio": {"p50": ratio(s.p50_ns, b.p50_ns), "p99": ratio(s.p99_ns, b.p99_ns),
                              "p999": ratio(s.p999_ns, b.p999_ns), "max": ratio(s.max_ns, b.max_ns)},
                    "lost": lost, "stale": stale,
                })
            })
            .collect();
        outln!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({"seconds_per_run": a.run.seconds, "rounds": a.rounds, "modes": v})
            )?
        );
    } else {
        for (wake, m, stale, lost) in &out {
            let rows: [(&str, &Histogram<u64>); 2] = [("stack", &m[0]), ("bare", &m[1])];
            outln!("== round trip, {} wake-ups, all rounds merged", wake.as_str());
            print!("{}", percentile_table(&rows));
            let (s, b) = (Percentiles::of(&m[0]), Percentiles::of(&m[1]));
            outln!(
                "ratio stack/bare: p50 {:.2}, p99 {:.2}, p99.9 {:.2}, max {:.2}; {lost} lost, {stale} stale",
                ratio(s.p50_ns, b.p50_ns),
                ratio(s.p99_ns, b.p99_ns),
                ratio(s.p999_ns, b.p999_ns),
                ratio(s.max_ns, b.max_ns)
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Run it.
pub fn run(c: BenchCommand) -> Result<ExitCode> {
    match c {
        BenchCommand::Ipc(a) => run_ipc(a),
        BenchCommand::Lockstep(a) => super::bench_lockstep::run(a),
        BenchCommand::IpcPeer(a) => {
            let cfg = flexjoint_common::config::Config::load(a.config.as_deref())?;
            signals::install_termination_handler();
            let instance = Instance::new(&a.instance)?;
            let (rt, _answered) = run_responder(&cfg, &instance, a.variant.into(), a.wake.into())?;
            for r in &rt.refusals {
                errln!("bench ipc: WARNING: responder: {r}; these are not real-time figures");
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Floor(a) => {
            let cfg = a.run.load()?;
            signals::install_termination_handler();
            let f = run_floor(&cfg, a.run.seconds);
            for r in &f.rt.refusals {
                errln!("bench floor: WARNING: {r}; this is not the real-time floor");
            }
            if let Some(dir) = &a.out {
                std::fs::create_dir_all(dir)?;
                std::fs::write(dir.join("wake_latency_floor.hgrm"), hgrm(&f.wake_latency))?;
                std::fs::write(dir.join("period_floor.hgrm"), hgrm(&f.period))?;
            }
            if a.run.json {
                let v = serde_json::json!({
                    "cycles": f.cycles,
                    "missed_periods": f.missed_periods,
                    "wake_latency": Percentiles::of(&f.wake_latency),
                    "period": Percentiles::of(&f.period),
                    "rt": f.rt.to_string(),
                    "rt_refusals": f.rt.refusals,
                });
                outln!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                print!("{}", percentile_table(&[("wake-up latency", &f.wake_latency), ("period", &f.period)]));
                outln!("floor: {} cycles, {} missed periods; {}", f.cycles, f.missed_periods, f.rt);
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Loop(a) => {
            a.run.load()?;
            let report = run_loop(&a.run.scenario, a.run.seconds)?;
            if a.run.json {
                outln!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                super::launch_report::print_timing(&report);
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Compare(a) => run_compare(a),
    }
}

/// What `bench compare` measures, one run of it: the yardstick (cyclictest or the home-made
/// floor) or the subject (the stack, or the floor itself).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Measured {
    /// Real cyclictest (Debian `rt-tests`) with the controller's settings.
    Cyclictest,
    /// `bench floor`: the controller's loop with an empty cycle.
    Floor,
    /// The full stack (`launch`), the controller's wake-up latency.
    Loop,
}

impl Measured {
    fn name(self) -> &'static str {
        match self {
            Self::Cyclictest => "cyclictest",
            Self::Floor => "floor",
            Self::Loop => "loop",
        }
    }

    /// One run of `seconds`.
    fn run(self, cfg: &flexjoint_common::config::Config, a: &CompareArgs) -> Result<Figures> {
        Ok(match self {
            Self::Cyclictest => {
                let settings = CyclictestSettings::of_controller(cfg, a.run.seconds);
                let r = cyclictest::run(&settings, &std::env::temp_dir())?;
                Figures::from_percentiles(&Percentiles::of(&r.wake_latency), None)
            }
            Self::Floor => {
                // In a thread of this process with the controller's settings (pinned, SCHED_FIFO,
                // PM QoS); the main thread keeps its normal scheduling and full affinity mask for
                // the children it starts (they inherit both).
                let floor =
                    std::thread::scope(|s| s.spawn(|| run_floor(cfg, a.run.seconds)).join().expect("floor thread"));
                for r in &floor.rt.refusals {
                    errln!("bench compare: WARNING: floor: {r}; this is not the real-time floor");
                }
                Figures::from_percentiles(&floor.wake(), Some(floor.missed_periods))
            }
            Self::Loop => loop_figures(&run_loop(&a.run.scenario, a.run.seconds)?)?,
        })
    }
}

fn run_compare(a: CompareArgs) -> Result<ExitCode> {
    let cfg = a.run.load()?;
    if a.rounds == 0 {
        return Err(super::UsageError("--rounds must be >= 1".to_owned()).into());
    }
    if a.reference == a.subject || a.reference == Measured::Loop {
        return Err(super::UsageError(format!(
            "--reference {} --subject {}: the reference is cyclictest or floor, the subject another of cyclictest, floor, loop",
            a.reference.name(),
            a.subject.name()
        ))
        .into());
    }
    signals::install_termination_handler();
    let mut background = Vec::new();
    if a.keep_awake {
        background.push(("keep-awake spinner", Background::keep_awake(cfg.realtime.controller_cpu)));
    }
    if a.load {
        background.push(("memory load", Background::memory_load(cfg.realtime.plant_cpu)));
    }
    for (what, b) in &background {
        for r in &b.rt.refusals {
            errln!("bench compare: WARNING: {what}: {r}");
        }
    }
    let (rn, sn) = (a.reference.name(), a.subject.name());
    let mut rounds = Vec::new();
    for r in 0..a.rounds {
        let f = a.reference.run(&cfg, &a)?;
        let l = a.subject.run(&cfg, &a)?;
        let ratio = |x: u64, y: u64| if y > 0 { x as f64 / y as f64 } else { f64::NAN };
        let ratios = [
            ratio(l.p50_ns, f.p50_ns),
            ratio(l.p99_ns, f.p99_ns),
            ratio(l.p999_ns, f.p999_ns),
            ratio(l.max_ns, f.max_ns),
        ];
        if !a.run.json {
            outln!(
                "round {}: {rn} p50/p99/p99.9/p99.99/max {} | {sn} {} | ratio p50/p99/p99.9/max {:.2}/{:.2}/{:.2}/{:.2}",
                r + 1,
                f.line(),
                l.line(),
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
    if a.run.json {
        let v = serde_json::json!({
            "reference": rn,
            "subject": sn,
            "seconds_per_run": a.run.seconds,
            "keep_awake": a.keep_awake,
            "load": a.load,
            "rounds": rounds.iter().map(|(f, l, r)| serde_json::json!({
                "reference": f, "subject": l,
                "ratio": {"p50": r[0], "p99": r[1], "p999": r[2], "max": r[3]},
            })).collect::<Vec<_>>(),
            "median_ratio": {"p50": medians[0], "p99": medians[1], "p999": medians[2], "max": medians[3]},
        });
        outln!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        outln!(
            "median ratio {sn}/{rn} over {} rounds: p50 {:.2}, p99 {:.2}, p99.9 {:.2}, max {:.2}",
            rounds.len(),
            medians[0],
            medians[1],
            medians[2],
            medians[3]
        );
    }
    Ok(ExitCode::SUCCESS)
}
