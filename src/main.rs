//! `flexjoint`: the one user-facing binary. Each role of the stack is a subcommand, and
//! `launch` re-runs this executable once per role, so the three processes are always the same
//! build (see ARCHITECTURE.md).
//!
//! Exit codes: 0 success, 1 runtime failure, 2 bad usage or bad config (nothing was started).

/// `print!` that never panics. A closed pipe (`| head`), a full disk or a vanished terminal must not
/// kill a process (`println!` panics on a write error, and the release build aborts on a panic):
/// output that cannot be written is dropped. Where the output *is* the result (`report`), use
/// [`cmd::write_stdout`], which returns the error.
macro_rules! out {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($t)*);
    }};
}

/// `println!` that never panics (see [`out!`]).
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

/// `eprintln!` that never panics (see [`out!`]).
macro_rules! errln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($t)*);
    }};
}

mod cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// DOB torque control of a flexible joint (Lee, Oh, Song): plant simulator, 1 kHz controller and
/// MCAP logger as separate processes over iceoryx2 shared memory.
///
/// Start here: `flexjoint launch` runs the whole stack on the defaults (the paper's Table 1) and
/// prints a report; `flexjoint simulate` runs plant and controller in one process, faster than
/// real time; `flexjoint config show` prints every parameter.
#[derive(Debug, Parser)]
#[command(name = "flexjoint", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print or validate the stack's TOML config.
    #[command(subcommand)]
    Config(cmd::config::ConfigCommand),
    /// Run plant and controller in lockstep in this process (deterministic, faster than real
    /// time) and print the tracking metrics.
    Simulate(cmd::simulate::SimulateArgs),
    /// Latency benchmarks against the machine's own floor: floor, loop, compare, ipc (method and
    /// results: BENCHMARKS.md; the Criterion micro-benchmarks are `cargo bench`).
    #[command(subcommand)]
    Bench(cmd::bench::BenchCommand),
    /// Read a recorded run (its MCAP file or run directory): counts and gaps per channel, tracking
    /// metrics, the timing tables the processes attached; `--plot DIR` draws it as PNGs.
    Report(cmd::report::ReportArgs),
    /// Run a recorded run's sensor samples through the controller again, in process: with the
    /// run's own config every command must come out bit for bit as recorded (exit 0, else 1 and
    /// the first cycle that differs); with --set/--config, the open-loop what-if, written beside
    /// the recorded commands into a new MCAP (docs/REPLAY.md).
    Replay(cmd::replay::ReplayArgs),
    /// Regenerate the paper's simulation section: Figs. 3 and 5-8 as PNGs (plus PD+DOB+FF) and a
    /// Markdown table of metrics and loop margins, for the Table 1 config and config/sea.toml.
    Reproduce(cmd::reproduce::ReproduceArgs),
    /// Margins of the sampled-data torque loop: poles, gain and phase margins, and the delay
    /// margin in microseconds (how late the controller may be before the loop goes unstable).
    Analyze(cmd::analyze::AnalyzeArgs),
    /// Print the driver contract of an instance: the iceoryx2 config, every service a joint driver
    /// opens with its QoS, the payloads' type names, sizes and field offsets, the timing duties
    /// (`--json` for a driver in any language to configure itself from).
    Contract(cmd::contract::ContractArgs),
    /// Check this host for what would hurt the loop's worst case (PREEMPT_RT, isolated CPU,
    /// interrupts, frequency, idle states, limits, a kernel memory monitor, a hypervisor), each with
    /// its fix; exit 0 only when nothing would.
    Doctor(cmd::doctor::DoctorArgs),
    /// Print the Foxglove layout for a config's stack: the one-joint layout, or one made for an
    /// arm's N joints (Foxglove: Layouts -> Import from file).
    Layout(cmd::layout::LayoutArgs),
    /// Print the Q31 filter's Bode data (the paper's Fig. 3): |Q|, phase, |1 - Q|, -3 dB point, peak.
    Bode(cmd::bode::BodeArgs),
    /// Run the plant simulator process (publishes sensor samples, applies motor commands).
    PlantSim(cmd::roles::PlantArgs),
    /// Run the 1 kHz torque controller process (pinned, SCHED_FIFO, memory locked).
    Controller(cmd::roles::ControllerArgs),
    /// Run the MCAP logger process (records every topic of the instance; with --zenoh-connect, a
    /// remote run, from its bridge).
    Logger(cmd::roles::LoggerArgs),
    /// Start plant-sim, controller and logger as three processes, supervise them, report.
    Launch(cmd::launch::LaunchArgs),
    /// Bridge every topic of a running instance onto Zenoh (normal priority, on the logger's CPU),
    /// for recording, watching and tuning it from another host (docs/REMOTE.md).
    Bridge(cmd::bridge::BridgeArgs),
    /// Read or change the running controller's tunable parameters (`controller.kp`,
    /// `controller.kd_s`, `controller.mode`, `controller.q_filter_time_constant_s`,
    /// `scenario.step_nm`; an arm's joints one by one: `arm.joint[i].kp`, `arm.joint[i].kd_s`,
    /// `arm.joint[i].q_filter_time_constant_s`, i from 1), checked as in a config file, applied at
    /// a cycle boundary.
    #[command(subcommand)]
    Param(cmd::param::ParamCommand),
    /// Publish bad samples (NaN, inf, absurd) into a running instance: fault injection for tests.
    #[command(hide = true)]
    Inject(cmd::inject::InjectArgs),
    /// Panic on purpose: checks that a panic aborts the process (tests/cli.rs).
    #[command(hide = true)]
    PanicCheck,
}

/// A panic ends the process where it happens: std's default hook prints the message (and the
/// backtrace, with RUST_BACKTRACE), then the process aborts, so no panic ever unwinds through the
/// 1 kHz cycle or leaves a half-done role running. This is what `panic = "abort"` gave; the release
/// profile keeps `unwind` only so that `cargo test --release` reuses the release build's
/// dependencies instead of compiling them all again (the test harness needs unwinding; BENCHMARKS.md
/// "The first build"). Checked by `tests/cli.rs` (`a_panic_aborts_the_process`).
fn abort_on_panic() {
    let print = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        print(info);
        std::process::abort();
    }));
}

fn main() -> ExitCode {
    abort_on_panic();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Config(c) => cmd::config::run(c),
        Command::Simulate(a) => cmd::simulate::run(a),
        Command::Bode(a) => cmd::bode::run(a),
        Command::Layout(a) => cmd::layout::run(a),
        Command::Analyze(a) => cmd::analyze::run(a),
        Command::Doctor(a) => cmd::doctor::run(a),
        Command::Contract(a) => cmd::contract::run(a),
        Command::Reproduce(a) => cmd::reproduce::run(a),
        Command::Report(a) => cmd::report::run(a),
        Command::Replay(a) => cmd::replay::run(a),
        Command::Bench(c) => cmd::bench::run(c),
        Command::PlantSim(a) => cmd::roles::run_plant(a),
        Command::Controller(a) => cmd::roles::run_controller(a),
        Command::Logger(a) => cmd::roles::run_logger(a),
        Command::Launch(a) => cmd::launch::run(a),
        Command::Bridge(a) => cmd::bridge::run(a),
        Command::Param(c) => cmd::param::run(c),
        Command::Inject(a) => cmd::inject::run(a),
        Command::PanicCheck => panic!("panic-check: a panic on purpose (the process must abort)"),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            errln!("flexjoint: error: {}", cmd::error_chain(&e));
            // Bad usage or bad config: nothing was started (exit 2, as clap's own usage errors).
            if e.downcast_ref::<flexjoint_common::config::ConfigError>().is_some()
                || e.downcast_ref::<cmd::UsageError>().is_some()
                || e.downcast_ref::<flexjoint_sim::SetupError>().is_some()
            {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
