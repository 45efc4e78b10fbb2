//! The process roles: `plant-sim`, `controller`, `logger`.

use super::UsageError;
use super::common_args::{ScenarioArgs, with_instance};
use anyhow::{Context, Result, bail};
use clap::Args;
use flexjoint_common::config::Config;
use flexjoint_common::report;
use flexjoint_common::samples::ControllerState;
use flexjoint_common::signals;
use flexjoint_common::timing::hgrm;
use flexjoint_nodes::controller::{self as ctrl, ControllerOptions, NoProbe};
use flexjoint_nodes::plant::{self as plant, PlantEnd, PlantOptions};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Arguments every process role takes.
#[derive(Debug, Clone, Args)]
pub struct RoleArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Instance name: namespaces the iceoryx2 resources; all processes of one stack use the same
    /// [default: from the config, "flexjoint"].
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// Lockstep instead of real time: the plant advances one period per command, the controller
    /// runs on sensor arrival; deterministic (reproduces `flexjoint simulate` bit for bit).
    #[arg(long)]
    pub lockstep: bool,
    /// Directory for this process's report (JSON) and `.hgrm` histograms.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Seconds to wait for the peer process before giving up.
    #[arg(long, value_name = "S", default_value_t = 30.0)]
    pub connect_timeout: f64,
}

impl RoleArgs {
    fn load(&self) -> Result<Config> {
        let cfg = with_instance(self.scenario.load_stack()?, self.instance.as_ref())?;
        cfg.check_host()?;
        if !(self.connect_timeout > 0.0 && self.connect_timeout.is_finite()) {
            return Err(UsageError(format!(
                "--connect-timeout must be a number of seconds > 0, not {}",
                self.connect_timeout
            ))
            .into());
        }
        Ok(cfg)
    }
}

/// Arguments of `flexjoint plant-sim`.
#[derive(Debug, Args)]
pub struct PlantArgs {
    #[command(flatten)]
    pub role: RoleArgs,
    /// Sensor subscribers (controller, logger, ...) to wait for before the scenario clock starts.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub wait_subscribers: usize,
}

/// Arguments of `flexjoint controller`.
#[derive(Debug, Args)]
pub struct ControllerArgs {
    #[command(flatten)]
    pub role: RoleArgs,
    /// Write every cycle's controller state as CSV to FILE at exit (seq, sensor_seq, per joint
    /// tau_d, tau_d', tau, tau', e, u, d_hat, tau_m, then wake latency, exec, flags; the paper's
    /// joint's columns named `tau_nm`, ..., an arm's `tau2_nm`, ... as in `simulate --csv`).
    #[arg(long, value_name = "FILE")]
    pub trace: Option<PathBuf>,
}

/// A report file of the run directory, written atomically (never left cut or empty).
fn write_out(dir: &Path, name: &str, contents: &str) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let path = dir.join(name);
    super::write_atomic(&path, contents.as_bytes()).with_context(|| format!("cannot write {}", path.display()))
}

/// One cell of the controller's per-cycle trace CSV: a counter or a value (each written as
/// `simulate --csv` writes its values, so the lockstep test compares the files column by column).
#[derive(serde::Serialize)]
#[serde(untagged)]
enum Cell {
    Count(u64),
    Value(f64),
}

/// The controller's per-cycle trace CSV (`--trace`): the [`ControllerState`] of every cycle
/// without its stamp; per joint the torque columns named as in `simulate --csv` (`tau_nm` for
/// the paper's joint, `tau2_nm` for an arm's joint 2).
fn trace_csv(trace: &[ControllerState], joints: usize) -> Result<Vec<u8>> {
    type Field = (&'static str, &'static str, fn(&ControllerState) -> &[f64; flexjoint_common::samples::MAX_JOINTS]);
    const FIELDS: [Field; 8] = [
        ("tau_d", "_nm", |s| &s.tau_d_nm),
        ("tau_d_rate", "_nm_s", |s| &s.tau_d_rate_nm_s),
        ("tau", "_nm", |s| &s.tau_nm),
        ("tau_rate", "_nm_s", |s| &s.tau_rate_nm_s),
        ("e", "_nm", |s| &s.e_nm),
        ("u", "_nm", |s| &s.u_nm),
        ("d_hat", "_nm", |s| &s.d_hat_nm),
        ("tau_m", "_nm", |s| &s.tau_m_nm),
    ];
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header = vec!["seq".to_owned(), "sensor_seq".to_owned()];
    for i in 0..joints {
        header.extend(FIELDS.iter().map(|(base, unit, _)| flexjoint_sim::joint_column(base, unit, i, joints)));
    }
    header.extend(["wake_latency_ns", "exec_ns", "flags"].map(String::from));
    w.write_record(&header)?;
    for s in trace {
        let mut row = vec![Cell::Count(s.seq), Cell::Count(s.sensor_seq)];
        for i in 0..joints {
            row.extend(FIELDS.iter().map(|(_, _, f)| Cell::Value(f(s)[i])));
        }
        row.extend([Cell::Count(s.wake_latency_ns), Cell::Count(s.exec_ns), Cell::Count(s.flags)]);
        w.serialize(row)?;
    }
    Ok(w.into_inner().map_err(|e| e.into_error())?)
}

/// The last process of an instance to exit removes its iceoryx2 files (nothing happens while any
/// other process of the instance is alive).
fn remove_leftovers_if_last(cfg: &Config) {
    super::remove_leftovers_if_none_alive(&cfg.instance);
}

/// `flexjoint plant-sim`.
pub fn run_plant(a: PlantArgs) -> Result<ExitCode> {
    let cfg = a.role.load()?;
    signals::install_termination_handler();
    let opts = PlantOptions {
        lockstep: a.role.lockstep,
        wait_subscribers: a.wait_subscribers,
        connect_timeout_s: a.role.connect_timeout,
    };
    errln!(
        "plant-sim: instance {:?}, {} mode, waiting for the controller{}",
        cfg.instance,
        if opts.lockstep { "lockstep" } else { "real-time" },
        if opts.wait_subscribers > 1 {
            format!(" and {} sensor subscribers", opts.wait_subscribers)
        } else {
            String::new()
        }
    );
    let run = plant::run(&cfg, &opts);
    remove_leftovers_if_last(&cfg);
    let run = run?;
    out!("{}", run.format());
    if let Some(dir) = &a.role.out {
        write_out(dir, "plant_report.json", &serde_json::to_string_pretty(&run.report)?)?;
        if !opts.lockstep {
            write_out(dir, "loop_delay.hgrm", &hgrm(&run.loop_delay))?;
            write_out(dir, "plant_tick_latency.hgrm", &hgrm(&run.tick_latency))?;
        }
    }
    if let PlantEnd::SafetyStop(reason) = &run.report.timing.end {
        bail!("plant-sim: safety stop: {reason}");
    }
    // A stack that never controlled anything must not report success.
    if run.report.timing.commands_applied == 0 && run.report.timing.end == PlantEnd::ScenarioComplete {
        bail!(
            "plant-sim: the scenario ran to its end without a single command applied ({} rejected): nothing was controlled",
            run.report.timing.commands_rejected
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// `flexjoint controller`.
pub fn run_controller(a: ControllerArgs) -> Result<ExitCode> {
    let cfg = a.role.load()?;
    super::common_args::check_gains(&cfg)?;
    signals::install_termination_handler();
    let opts = ControllerOptions {
        lockstep: a.role.lockstep,
        connect_timeout_s: a.role.connect_timeout,
        trace: a.trace.is_some(),
        max_cycles: None,
    };
    errln!(
        "controller: instance {:?}, {} mode, {} , waiting for sensor samples",
        cfg.instance,
        if opts.lockstep { "lockstep" } else { "real-time" },
        cfg.controller.mode
    );
    let run = ctrl::run(&cfg, &opts, &mut NoProbe);
    remove_leftovers_if_last(&cfg);
    let run = run?;
    out!("{}", ctrl::format_report(&run));
    if let Some(dir) = &a.role.out {
        write_out(dir, "controller_report.json", &serde_json::to_string_pretty(&run.report)?)?;
        if !opts.lockstep {
            let h = &run.histograms;
            write_out(dir, "wake_latency.hgrm", &hgrm(&h.wake_latency))?;
            write_out(dir, "period.hgrm", &hgrm(&h.period))?;
            write_out(dir, "exec.hgrm", &hgrm(&h.exec))?;
            write_out(dir, "sensor_age.hgrm", &hgrm(&h.sensor_age))?;
        }
    }
    if let Some(path) = &a.trace {
        let bytes = trace_csv(&run.trace, cfg.joint_count())?;
        super::write_atomic(path, &bytes).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let ctrl::ControllerEnd::PlantSilent(secs) = run.report.end {
        bail!("plant silent for {secs} s: sensor samples stopped without a SHUTDOWN sample (plant dead or hung)");
    }
    if run.report.end == ctrl::ControllerEnd::SecondSensorSource {
        bail!(
            "a second sensor source on instance {:?} ({} samples refused): one plant per controller; the run was ended and the plant told to shut down (is a second plant-sim or driver running on this instance?)",
            cfg.instance,
            run.report.timing.sensor_samples_from_second_publisher
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Arguments of `flexjoint logger`.
#[derive(Debug, Args)]
pub struct LoggerArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Instance name to record [default: from the config, "flexjoint"].
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// Run directory: the file is DIR/flexjoint.mcap, next to the processes' reports and `.hgrm`
    /// files, which are attached to it [default: <logger.output_dir>/<date>-<time>-<instance>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Keep recording until SIGINT/SIGTERM instead of ending 200 ms after the plant's last sample.
    #[arg(long)]
    pub until_signal: bool,
    /// The stack runs in lockstep (pass the same as to plant-sim and controller): delivery is then
    /// lossless — publishers wait for the logger instead of overwriting its oldest samples.
    #[arg(long)]
    pub lockstep: bool,
    #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1, default_missing_value = super::live_addr::DEFAULT_LIVE_ADDR,
          value_parser = super::live_addr::parse_live_addr, help = super::live_addr::LIVE_SHORT_HELP,
          long_help = super::live_addr::LIVE_HELP)]
    pub live: Option<std::net::SocketAddr>,
    /// With --live: let the live view's clients change parameters (off by default: any local user
    /// can reach the live view, and the protocol carries no identity; docs/LOGGING.md). For a
    /// remote run the robot's bridge must allow it too (`launch --remote-tuning`).
    #[arg(long, requires = "live")]
    pub live_tuning: bool,
    /// Record a remote run: with --zenoh-connect (or --zenoh-listen) the logger records the
    /// instance from its Zenoh bridge (`launch --zenoh-listen` on the robot) instead of iceoryx2,
    /// never touching this host's shared memory, and ends by itself when the run ends.
    #[command(flatten)]
    pub zenoh: super::zenoh_args::ZenohArgs,
    /// Remote run: seconds to wait for the bridge at start, and for a vanished bridge to come back.
    #[arg(long, value_name = "S", default_value_t = 30.0)]
    pub connect_timeout: f64,
    /// The run's epoch MONO_NS:UNIX_NS (launch passes the bridge the same one).
    #[arg(long, value_name = "MONO_NS:UNIX_NS", hide = true)]
    pub epoch: Option<flexjoint_common::clock::EpochMap>,
}

/// `flexjoint logger --zenoh-connect`: a remote run, recorded from its bridge.
fn run_remote_logger(a: LoggerArgs, cfg: Config) -> Result<ExitCode> {
    use flexjoint_nodes::logger::remote::{self, RemoteEnd, RemoteOptions};
    if a.lockstep || a.until_signal || a.epoch.is_some() {
        return Err(UsageError(
            "--lockstep, --until-signal and --epoch are for a local logger; a remote logger takes them from the bridge and ends with the run".to_owned(),
        )
        .into());
    }
    if !(a.connect_timeout > 0.0 && a.connect_timeout.is_finite()) {
        return Err(UsageError(format!(
            "--connect-timeout must be a number of seconds > 0, not {}",
            a.connect_timeout
        ))
        .into());
    }
    let dir = a.out.clone().unwrap_or_else(|| default_run_dir(&cfg));
    let opts = RemoteOptions {
        endpoints: a.zenoh.endpoints(&cfg),
        dir: dir.clone(),
        connect_timeout_s: a.connect_timeout,
        live: a.live,
        live_tuning: a.live_tuning,
    };
    let run = remote::run_remote(&cfg, &opts)?;
    print_logger_report(&run.report);
    let receipt = run.report.remote.unwrap_or_default();
    if receipt.malformed > 0 {
        errln!("logger: WARNING: {} messages from the bridge were not understood and skipped", receipt.malformed);
    }
    if receipt.foreign > 0 {
        errln!(
            "logger: WARNING: {} messages under the run's keys did not come from the run's bridge: refused, not in the file",
            receipt.foreign
        );
    }
    write_out(&dir, report::LOGGER_REPORT, &serde_json::to_string_pretty(&run.report)?)?;
    match run.end {
        RemoteEnd::RunEnded | RemoteEnd::Signal(_) => Ok(ExitCode::SUCCESS),
        RemoteEnd::BridgeLost => {
            errln!(
                "logger: the bridge vanished and did not come back within {} s: the file holds the run until then",
                a.connect_timeout
            );
            Ok(ExitCode::from(1))
        }
    }
}

/// `flexjoint logger`.
pub fn run_logger(a: LoggerArgs) -> Result<ExitCode> {
    let cfg = with_instance(a.scenario.load_stack()?, a.instance.as_ref())?;
    cfg.check_host()?;
    signals::install_termination_handler();
    if a.zenoh.given() {
        return run_remote_logger(a, cfg);
    }
    let dir = a.out.clone().unwrap_or_else(|| default_run_dir(&cfg));
    let opts = flexjoint_nodes::logger::LoggerOptions {
        dir: dir.clone(),
        exit_on_plant_shutdown: !a.until_signal,
        lockstep: a.lockstep,
        live: a.live,
        live_tuning: a.live_tuning,
        epoch: a.epoch,
    };
    let report = flexjoint_nodes::logger::run(&cfg, &opts);
    remove_leftovers_if_last(&cfg);
    let report = report?;
    print_logger_report(&report);
    write_out(&dir, report::LOGGER_REPORT, &serde_json::to_string_pretty(&report)?)?;
    Ok(ExitCode::SUCCESS)
}

fn print_logger_report(report: &flexjoint_common::report::LoggerReport) {
    for (topic, s) in &report.logged.topics {
        outln!("logger: {topic:<20} {:>8} messages, {} gaps", s.messages, s.gaps);
    }
    outln!(
        "logger: {} ({} bytes, {:.1} s, {:.0} MB/h, {} per message) ended by {}",
        report.path,
        report.logged.file_bytes,
        report.duration_s,
        report.logged.mb_per_hour,
        report.logged.mean_write_ns.map_or("-".to_owned(), |w| format!("{:.2} us", w / 1000.0)),
        report.end
    );
    if let Some(l) = &report.logged.live {
        outln!(
            "logger: live view ws://{}: {} connections ({} closed over its limit of {}), {} messages sent, {} dropped (queue full), {} parameter changes applied, {} refused",
            l.address,
            l.connections,
            l.closed_over_limit,
            l.max_clients,
            l.sent,
            l.dropped,
            l.tuning.applied,
            l.tuning.refused
        );
    }
}

/// `<logger.output_dir>/<YYYYmmdd-HHMMSS>-<instance>` in UTC.
pub fn default_run_dir(cfg: &Config) -> PathBuf {
    PathBuf::from(&cfg.logger.output_dir).join(run_dir_name(time::OffsetDateTime::now_utc(), &cfg.instance))
}

/// `<YYYYmmdd-HHMMSS>-<instance>` of a UTC time.
fn run_dir_name(at: time::OffsetDateTime, instance: &str) -> String {
    let at = at.to_offset(time::UtcOffset::UTC);
    format!(
        "{:04}{:02}{:02}-{:02}{:02}{:02}-{instance}",
        at.year(),
        u8::from(at.month()),
        at.day(),
        at.hour(),
        at.minute(),
        at.second()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_dir_names_sort_by_utc_time() {
        let at = |unix_s: i64| time::OffsetDateTime::from_unix_timestamp(unix_s).unwrap();
        assert_eq!(run_dir_name(at(0), "fj"), "19700101-000000-fj");
        // A leap day, one second before midnight, and the second after.
        assert_eq!(run_dir_name(at(1_709_251_199), "fj"), "20240229-235959-fj");
        assert_eq!(run_dir_name(at(1_709_251_200), "fj"), "20240301-000000-fj");
        // A time given in another offset is named by its UTC time.
        let east = at(1_709_251_200).to_offset(time::UtcOffset::from_hms(2, 0, 0).unwrap());
        assert_eq!(run_dir_name(east, "a"), "20240301-000000-a");
    }
}
