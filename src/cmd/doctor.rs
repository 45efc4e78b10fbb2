//! `flexjoint doctor`: is this host fit for the loop? (`flexjoint_rt::doctor`). Exit 0 only when
//! nothing found would hurt the loop's worst case; 1 otherwise.

use anyhow::Result;
use clap::Args;
use flexjoint_common::config::Config;
use flexjoint_rt::doctor::{HostTree, Limits, LoopNeeds, examine, passes, render};
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `flexjoint doctor`.
#[derive(Debug, Args)]
#[command(
    after_help = "Checks: kernel preemption (PREEMPT_RT; a PREEMPT_DYNAMIC kernel's mode, none/voluntary/full), the loop's CPU isolated (isolcpus) and tickless \
(nohz_full), device interrupts allowed on it, its cpufreq governor and idle states, RT throttling \
(sched_rt_runtime_us), timer migration, this process's memlock and rtprio limits, swap, a hypervisor (and its \
stolen time). Each finding says what it means for the loop and the command that changes it; `hurts` marks what \
would make a latency figure this host's rather than the stack's (docs/REALTIME.md, \"Is this host fit for the \
loop?\")."
)]
pub struct DoctorArgs {
    /// TOML config: the loop's CPU (`realtime.controller_cpu`) and priority
    /// (`realtime.controller_priority`) [default: the defaults, CPU 1, priority 80].
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Read /proc and /sys under DIR instead of / (a copy of another host's, or a test's tree).
    #[arg(long, value_name = "DIR", default_value = "/")]
    root: PathBuf,
    /// Print JSON (`passes`, `findings`: check, status ok/note/hurts, found, meaning, fix).
    #[arg(long)]
    json: bool,
}

/// Run it.
pub fn run(a: DoctorArgs) -> Result<ExitCode> {
    let cfg = Config::load(a.config.as_deref())?;
    anyhow::ensure!(a.root.is_dir(), super::UsageError(format!("--root {}: not a directory", a.root.display())));
    let need = LoopNeeds { cpu: cfg.realtime.controller_cpu, priority: u64::from(cfg.realtime.controller_priority) };
    let findings = examine(&HostTree::at(&a.root), need, Limits::of_this_process());
    let ok = passes(&findings);
    if a.json {
        let v = serde_json::json!({ "passes": ok, "cpu": need.cpu, "findings": findings });
        super::write_stdout(&format!("{}\n", serde_json::to_string_pretty(&v)?))?;
    } else {
        super::write_stdout(&format!(
            "== flexjoint doctor: the loop on CPU {}, SCHED_FIFO {}\n{}",
            need.cpu,
            need.priority,
            render(&findings)
        ))?;
    }
    Ok(if ok { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
