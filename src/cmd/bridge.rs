//! `flexjoint bridge`: the stack's topics onto Zenoh, for another host (docs/REMOTE.md).

use super::UsageError;
use super::common_args::{ScenarioArgs, with_instance};
use super::zenoh_args::ZenohArgs;
use anyhow::Result;
use clap::Args;
use flexjoint_common::clock::EpochMap;
use flexjoint_common::report::BRIDGE_REPORT;
use flexjoint_common::signals;
use flexjoint_nodes::bridge::{self, BridgeOptions};
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `flexjoint bridge`.
#[derive(Debug, Args)]
pub struct BridgeArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Instance to bridge [default: from the config, "flexjoint"].
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// The run directory: its reports and histograms go to remote loggers at the end of the run,
    /// and the bridge's report is written there.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The stack runs in lockstep (pass the same as to the other processes).
    #[arg(long)]
    pub lockstep: bool,
    /// Keep bridging until SIGINT/SIGTERM instead of ending 200 ms after the plant's last sample.
    #[arg(long)]
    pub until_signal: bool,
    /// Wait up to S seconds for a remote subscriber (a remote logger) before subscribing to the
    /// stack, whose scenario clock waits for the bridge: a remote logger started first then
    /// records the run from its first sample.
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    pub wait_remote: f64,
    /// The run's epoch MONO_NS:UNIX_NS (launch passes the logger's, so both files share it).
    #[arg(long, value_name = "MONO_NS:UNIX_NS", hide = true)]
    pub epoch: Option<EpochMap>,
    /// Forward parameter changes asked over Zenoh (`bridge/param`: a remote live view or tool) to
    /// the controller. Off by default: every remote change is refused, saying so. Needs Zenoh
    /// authentication in the config (`zenoh.users_file`, `zenoh.tuning_users`): only those users'
    /// changes are taken, by Zenoh's access control (docs/REMOTE.md).
    #[arg(long)]
    pub remote_tuning: bool,
}

/// `flexjoint bridge`.
pub fn run(a: BridgeArgs) -> Result<ExitCode> {
    let cfg = with_instance(a.scenario.load_stack()?, a.instance.as_ref())?;
    cfg.check_host()?;
    let endpoints = a.zenoh.endpoints(&cfg);
    if endpoints.is_empty() {
        return Err(UsageError(
            "the bridge needs somewhere to listen or connect: --zenoh-listen tcp/0.0.0.0:7447, --zenoh-connect tcp/HOST:7447, or zenoh.listen/zenoh.connect in the config".to_owned(),
        )
        .into());
    }
    if !(a.wait_remote >= 0.0 && a.wait_remote <= 3600.0) {
        return Err(UsageError(format!("--wait-remote must be 0 ..= 3600 s, not {}", a.wait_remote)).into());
    }
    if a.remote_tuning
        && let Some(why) = cfg.zenoh.remote_tuning_refusal()
    {
        return Err(UsageError(why).into());
    }
    signals::install_termination_handler();
    let opts = BridgeOptions {
        wait_remote_s: a.wait_remote,
        endpoints,
        lockstep: a.lockstep,
        dir: a.out.clone(),
        exit_on_plant_shutdown: !a.until_signal,
        epoch: a.epoch,
        remote_tuning: a.remote_tuning,
    };
    errln!("bridge: instance {:?} to Zenoh ({})", cfg.instance, opts.endpoints);
    let report = bridge::run(&cfg, &opts)?;
    for (topic, t) in &report.topics {
        outln!("bridge: {topic:<24} {:>8} received, {:>8} published, {} dropped", t.received, t.published, t.dropped);
    }
    outln!(
        "bridge: remote subscribers joined {} times, left {} times; {} parameter changes forwarded; end of run {}; ended by {}",
        report.remote_joined,
        report.remote_left,
        report.param_requests,
        if report.end_sent { "published" } else { "NOT published" },
        report.end
    );
    if let Some(dir) = &a.out {
        super::write_atomic(&dir.join(BRIDGE_REPORT), serde_json::to_string_pretty(&report)?.as_bytes())?;
    }
    Ok(ExitCode::SUCCESS)
}
