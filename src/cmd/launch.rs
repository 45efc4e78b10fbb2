//! `flexjoint launch`: the whole stack with one command, supervised.
//!
//! Why a supervisor and not three `&`-jobs: a control stack that keeps running half-dead is worse
//! than one that stops. Launch starts the logger, the controller and the plant simulator (this same
//! executable, re-run with the role subcommand), each in its own process group with its CPU
//! placement from the config, and watches them:
//! - the scenario clock starts only when all three are connected (the plant waits for the
//!   controller's command publisher and for two sensor subscribers, controller and logger);
//! - a child that dies, or a run that overstays its deadline (hangs), stops the others in order —
//!   controller, plant, then the logger after it drained — so the MCAP is always finished; the exit
//!   code is non-zero and the message names the child and how it ended;
//! - Ctrl-C / SIGTERM stop everything in the same order;
//! - orphan guard: every child gets `PR_SET_PDEATHSIG(SIGTERM)` (and checks its parent is still
//!   the launcher right after setting it, closing the fork/exec race), so killing the launcher —
//!   even with SIGKILL — never leaves a child running.
//!
//! Children's stdout/stderr go to `<run dir>/<role>.log`; warnings and errors the processes publish
//! on the events topic are echoed live on stderr; a status line shows progress.

use super::common_args::{ScenarioArgs, with_instance};
use super::roles::default_run_dir;
use anyhow::{Context, Result, bail};
use clap::Args;
use flexjoint_common::samples::LogLevel;
use flexjoint_common::signals;
use flexjoint_common::verdict::Verdict;
use flexjoint_ipc::runtime_dir::InstanceLock;
use flexjoint_ipc::services::{self, Instance};
use std::io::{IsTerminal, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Arguments of `flexjoint launch`.
#[derive(Debug, Args)]
pub struct LaunchArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Lockstep instead of real time (deterministic, faster than real time, no RT settings).
    #[arg(long)]
    pub lockstep: bool,
    /// Run directory for the MCAP file, reports, histograms and process logs
    /// [default: <logger.output_dir>/<date>-<time>-<instance>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Instance name (namespaces the iceoryx2 resources) [default: from the config].
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// Print the final report as JSON (stable keys, see docs/LAUNCH.md) instead of text.
    #[arg(long)]
    pub json: bool,
    /// If the logger dies, keep the control run going (said loudly, and in the report's
    /// `logger_lost`; the MCAP keeps its complete chunks) instead of stopping the stack.
    /// Real time only: in lockstep a dead logger would block the publishers.
    #[arg(long)]
    pub keep_running_without_logger: bool,
    #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1, default_missing_value = super::live_addr::DEFAULT_LIVE_ADDR,
          value_parser = super::live_addr::parse_live_addr, help = super::live_addr::LIVE_SHORT_HELP,
          long_help = super::live_addr::LIVE_HELP)]
    pub live: Option<std::net::SocketAddr>,
    /// With --zenoh-listen/--zenoh-connect (or endpoints in the config's [zenoh]), launch also starts
    /// `flexjoint bridge`: every topic onto Zenoh for a remote logger, view or tuning tool
    /// (docs/REMOTE.md). The network never holds up the run: a bridge that fails is reported and
    /// the run goes on.
    #[command(flatten)]
    pub zenoh: super::zenoh_args::ZenohArgs,
    /// With a bridge: hold the scenario's start up to S seconds until a remote subscriber (a
    /// remote logger started first) is there, so it records the run from its first sample.
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    pub wait_remote: f64,
    /// With --live: let the live view's clients change parameters (Foxglove's Parameters panel).
    /// Off by default: the live view listens on 127.0.0.1, open to every local user, and the
    /// protocol carries no identity. With it on, changes are taken only while every local client
    /// of the live view is this user's (by the kernel's socket table), as `flexjoint param` is
    /// limited to this user by iceoryx2's owner-only files; clients from other hosts cannot be
    /// told apart (docs/LOGGING.md).
    #[arg(long, requires = "live")]
    pub live_tuning: bool,
    /// With a bridge: forward parameter changes asked over Zenoh to the controller (off by
    /// default: refused, saying so). Needs Zenoh authentication in the config
    /// (`zenoh.users_file`, `zenoh.tuning_users`; docs/REMOTE.md).
    #[arg(long)]
    pub remote_tuning: bool,
    /// A joint driver runs the joint instead of plant-sim (docs/DRIVER.md): launch starts the
    /// logger and the controller, waits for the driver's sensor samples per the contract's start
    /// handshake, supervises it (its death is detected and named), reports and records as usual
    /// ("no plant report: external driver") and ends when the driver sends SHUTDOWN. With a command
    /// after `--`, launch starts the driver itself, like its own processes, with FLEXJOINT_INSTANCE,
    /// FLEXJOINT_CONFIG (the run's config file), FLEXJOINT_LOCKSTEP (0/1),
    /// FLEXJOINT_SENSOR_SUBSCRIBERS and FLEXJOINT_RUN_DIR in its environment and its output in
    /// <run dir>/driver.log; without one it waits --driver-timeout seconds for a driver started
    /// by hand (start it after launch says so).
    #[arg(long)]
    pub external_plant: bool,
    /// With --external-plant and no driver command: how long to wait for the driver's first
    /// sensor publisher [s].
    #[arg(long, value_name = "S", default_value_t = 60.0, requires = "external_plant")]
    pub driver_timeout: f64,
    /// With --external-plant: the driver's command line, e.g.
    /// `-- python3 examples/python/plant.py`.
    #[arg(last = true, value_name = "DRIVER", requires = "external_plant")]
    pub driver: Vec<String>,
}

/// The process that runs the joint: plant-sim, a driver launch started, or a driver started by
/// hand that launch found by its sensor publisher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PlantRole {
    PlantSim,
    Driver,
    ExternalPeer,
}

impl PlantRole {
    fn name(self) -> &'static str {
        match self {
            PlantRole::PlantSim => "plant-sim",
            PlantRole::Driver | PlantRole::ExternalPeer => "driver",
        }
    }
}

/// A driver started by hand, supervised through a pidfd of the process owning the sensor
/// publisher: readable once it ended (a pidfd never names a reused pid).
struct ExternalPeer {
    who: String,
    pidfd: i32,
    gone: bool,
}

impl ExternalPeer {
    fn open(name: &str, pid: u32) -> Result<Self> {
        // SAFETY: pidfd_open takes a pid and flags; the result is a descriptor we own (or -1).
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) } as i32;
        if fd < 0 {
            bail!("cannot watch the driver {name} (pid {pid}): pidfd_open: {}", std::io::Error::last_os_error());
        }
        Ok(Self { who: format!("{name} (pid {pid})"), pidfd: fd, gone: false })
    }
    fn poll(&mut self) -> bool {
        if !self.gone {
            let mut p = libc::pollfd { fd: self.pidfd, events: libc::POLLIN, revents: 0 };
            // SAFETY: one valid pollfd, no wait.
            self.gone = unsafe { libc::poll(&mut p, 1, 0) } > 0;
        }
        self.gone
    }
}

impl Drop for ExternalPeer {
    fn drop(&mut self) {
        // SAFETY: our descriptor, closed once.
        unsafe { libc::close(self.pidfd) };
    }
}

/// A supervised child process.
struct Supervised {
    role: &'static str,
    child: Child,
    status: Option<ExitStatus>,
}

impl Supervised {
    fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status
    }
    fn signal(&self, sig: i32) {
        if self.status.is_none() {
            // SAFETY: kill on the pid of a child we own (not yet reaped).
            unsafe { libc::kill(self.child.id() as i32, sig) };
        }
    }
    /// SIGTERM, wait up to `grace`, then SIGKILL.
    fn stop(&mut self, grace: Duration) {
        if self.poll().is_some() {
            return;
        }
        self.signal(libc::SIGTERM);
        let t = Instant::now();
        while t.elapsed() < grace {
            if self.poll().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.signal(libc::SIGKILL);
        self.status = self.child.wait().ok();
    }
}

fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("killed by signal {s} ({})", signal_name(s)),
        _ => "unknown status".to_owned(),
    }
}

fn signal_name(s: i32) -> &'static str {
    match s {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGSTOP => "SIGSTOP",
        _ => "signal",
    }
}

/// Why a role ended badly, in its own words: the last error line of `<dir>/<role>.log` (what its
/// `main` printed before exiting), as " (ROLE: error: ...)", or "" when the log says nothing.
fn reason_in_log(dir: &Path, role: &str) -> String {
    let Ok(log) = std::fs::read_to_string(dir.join(format!("{role}.log"))) else { return String::new() };
    let Some(line) = log.lines().rev().map(str::trim).find(|l| l.contains("error:")) else { return String::new() };
    let line = line.trim_start_matches("flexjoint: ");
    let short: String = line.chars().take(300).collect();
    format!(" ({role}: {short}{})", if short.len() < line.len() { "..." } else { "" })
}

/// Start one of the stack's roles: this executable, re-run with the role subcommand.
fn spawn(role: &'static str, args: &[String], dir: &Path) -> Result<Supervised> {
    let exe = std::env::current_exe().context("cannot find the flexjoint executable")?;
    let mut cmd = Command::new(exe);
    cmd.arg(role).args(args);
    spawn_command(role, cmd, dir)
}

/// Start `cmd` as the supervised `role`: its own process group, output in `<dir>/<role>.log`,
/// no stdin, and killed with the launcher.
fn spawn_command(role: &'static str, mut cmd: Command, dir: &Path) -> Result<Supervised> {
    let log = std::fs::File::create(dir.join(format!("{role}.log")))
        .with_context(|| format!("cannot create {}/{role}.log", dir.display()))?;
    // SAFETY: getpid is async-signal-safe.
    let launcher = unsafe { libc::getpid() };
    cmd.stdin(Stdio::null()).stdout(log.try_clone()?).stderr(log).process_group(0);
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong, 0, 0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The launcher may have died before prctl took effect: then our parent is not it.
            if libc::getppid() != launcher {
                libc::_exit(1);
            }
            Ok(())
        });
    }
    let child = cmd.spawn().with_context(|| format!("cannot start {role}"))?;
    Ok(Supervised { role, child, status: None })
}

/// `flexjoint launch`.
pub fn run(a: LaunchArgs) -> Result<ExitCode> {
    let cfg = with_instance(a.scenario.load_stack()?, a.instance.as_ref())?;
    cfg.check_host()?;
    super::common_args::check_gains(&cfg)?;
    if a.keep_running_without_logger && a.lockstep {
        return Err(super::UsageError(
            "--keep-running-without-logger is for real-time runs: in lockstep every sample is delivered losslessly, so a dead logger would block the stack".to_owned(),
        )
        .into());
    }
    if !(a.wait_remote >= 0.0 && a.wait_remote <= 3600.0) {
        return Err(super::UsageError(format!("--wait-remote must be 0 ..= 3600 s, not {}", a.wait_remote)).into());
    }
    if !(a.driver_timeout > 0.0 && a.driver_timeout <= 3600.0) {
        return Err(
            super::UsageError(format!("--driver-timeout must be > 0 and <= 3600 s, not {}", a.driver_timeout)).into()
        );
    }
    let plant_role = match (a.external_plant, a.driver.is_empty()) {
        (false, _) => PlantRole::PlantSim,
        (true, false) => PlantRole::Driver,
        (true, true) => PlantRole::ExternalPeer,
    };
    if a.wait_remote > 0.0 && a.zenoh.endpoints(&cfg).is_empty() {
        return Err(
            super::UsageError("--wait-remote needs a bridge: --zenoh-listen or --zenoh-connect".to_owned()).into()
        );
    }
    if a.remote_tuning {
        if a.zenoh.endpoints(&cfg).is_empty() {
            return Err(super::UsageError(
                "--remote-tuning needs a bridge: --zenoh-listen or --zenoh-connect".to_owned(),
            )
            .into());
        }
        if let Some(why) = cfg.zenoh.remote_tuning_refusal() {
            return Err(super::UsageError(why).into());
        }
    }
    signals::install_termination_handler();
    // Claim the instance before anything else (atomic: two launches started in the same instant
    // cannot both pass); the flock is held until launch exits, whatever ends it.
    let _claim = InstanceLock::claim(&cfg.instance)?;
    let dir = a.out.clone().unwrap_or_else(|| default_run_dir(&cfg));
    let config_path = claim_run_dir(&dir, &cfg.to_toml_string())?;

    // A stack of this instance must not be running (a `flexjoint param` asking it is not one); a
    // crashed one's leftovers are removed.
    let instance = Instance::for_mode(&cfg.instance, a.lockstep)?;
    let alive = instance.alive_stack_nodes()?;
    if alive > 0 {
        bail!(
            "instance {:?} is in use: {alive} live process(es) of it are running; stop them or choose another --instance{}",
            cfg.instance,
            if a.external_plant {
                " (with --external-plant, start the driver after launch: it waits for the stack)"
            } else {
                ""
            }
        );
    }
    instance.remove_leftovers()?;
    // The launcher does not pin itself before its children are started: they inherit its affinity
    // mask, and the controller could then not be pinned to its own CPU.

    let node = instance.create_node("launch")?;
    let sensor_svc = services::open_sensor(&node)?;
    let timing_svc = services::open_controller_timing(&node)?;
    let events_svc = services::open_events(&node)?;
    let timing_sub = services::subscriber(&timing_svc, "timing subscriber", Some(services::port_qos::TIMING))?;
    let events_sub = services::subscriber(&events_svc, "events subscriber", Some(services::port_qos::EVENTS))?;

    let common: Vec<String> =
        ["--config".to_owned(), config_path.display().to_string(), "--instance".to_owned(), cfg.instance.to_string()]
            .into_iter()
            .collect();
    let out_args = vec!["--out".to_owned(), dir.display().to_string()];
    // One epoch for the run: the logger's file and the bridge's messages carry the same stamps.
    let epoch = vec!["--epoch".to_owned(), flexjoint_common::clock::EpochMap::now().to_string()];
    let with_bridge = !a.zenoh.endpoints(&cfg).is_empty();
    let mut bridge_lost: Option<String> = None;
    let lockstep: Vec<String> = if a.lockstep { vec!["--lockstep".to_owned()] } else { vec![] };
    let started = Instant::now();
    let mut children: Vec<Supervised> = Vec::new();
    let mut failure: Option<String> = None;
    let mut logger_lost: Option<String> = None;

    // 1. The logger, and wait until it subscribed (so it records from the first sample).
    let mut live: Vec<String> = a.live.map(|addr| vec!["--live".to_owned(), addr.to_string()]).unwrap_or_default();
    if a.live_tuning {
        live.push("--live-tuning".to_owned());
    }
    children.push(spawn(
        "logger",
        &[common.clone(), out_args.clone(), lockstep.clone(), live, epoch.clone(), vec!["--until-signal".to_owned()]]
            .concat(),
        &dir,
    )?);
    let t = Instant::now();
    while services::subscriber_count(&sensor_svc) < 1 {
        if let Some(s) = children[0].poll() {
            failure =
                Some(format!("logger ended before it was ready ({}); see {}/logger.log", describe(s), dir.display()));
            break;
        }
        if t.elapsed() > Duration::from_secs(20) {
            failure = Some("logger did not subscribe within 20 s".to_owned());
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    if let (None, Some(addr)) = (&failure, a.live) {
        let at =
            if addr.port() == 0 { format!("{}/logger.log says where", dir.display()) } else { format!("ws://{addr}") };
        errln!("flexjoint launch: live view: {at} (Foxglove: Open connection -> Foxglove WebSocket)");
    }
    // 1b. The Zenoh bridge, if asked for, and wait until it subscribed (a remote logger then gets
    // the run from its first sample). One that fails is reported; the run goes on without it.
    if failure.is_none() && with_bridge {
        children.push(spawn(
            "bridge",
            &[
                common.clone(),
                out_args.clone(),
                lockstep.clone(),
                a.zenoh.to_args(),
                epoch,
                vec!["--until-signal".to_owned(), "--wait-remote".to_owned(), a.wait_remote.to_string()],
                if a.remote_tuning { vec!["--remote-tuning".to_owned()] } else { vec![] },
            ]
            .concat(),
            &dir,
        )?);
        let t = Instant::now();
        let bridge = children.last_mut().expect("just pushed");
        while services::subscriber_count(&sensor_svc) < 2 {
            if let Some(s) = bridge.poll() {
                bridge_lost = Some(format!("failed to start ({}): see {}/bridge.log", describe(s), dir.display()));
                break;
            }
            if t.elapsed() > Duration::from_secs_f64(20.0 + a.wait_remote) {
                bridge.stop(Duration::from_secs(3));
                bridge_lost = Some(format!("did not subscribe within {} s (stopped)", 20.0 + a.wait_remote));
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        if let Some(l) = &bridge_lost {
            errln!("flexjoint launch: WARNING: zenoh bridge {l}; the run goes on WITHOUT REMOTE ACCESS");
        }
    }
    let sensor_subscribers = if with_bridge && bridge_lost.is_none() { 3 } else { 2 };
    // 2. Controller, 3. plant (which starts the scenario clock once all are connected) or driver.
    let mut peer: Option<ExternalPeer> = None;
    // A driver started by hand takes its time: the run's deadline counts from when it came.
    let mut waited_for_driver = Duration::ZERO;
    if failure.is_none() {
        children.push(spawn("controller", &[common.clone(), out_args.clone(), lockstep.clone()].concat(), &dir)?);
        match plant_role {
            PlantRole::PlantSim => children.push(spawn(
                "plant-sim",
                &[
                    common.clone(),
                    out_args.clone(),
                    lockstep.clone(),
                    vec!["--wait-subscribers".to_owned(), sensor_subscribers.to_string()],
                ]
                .concat(),
                &dir,
            )?),
            PlantRole::Driver => {
                let mut cmd = Command::new(&a.driver[0]);
                cmd.args(&a.driver[1..])
                    .env("FLEXJOINT_INSTANCE", cfg.instance.to_string())
                    .env("FLEXJOINT_CONFIG", &config_path)
                    .env("FLEXJOINT_LOCKSTEP", if a.lockstep { "1" } else { "0" })
                    .env("FLEXJOINT_SENSOR_SUBSCRIBERS", sensor_subscribers.to_string())
                    .env("FLEXJOINT_RUN_DIR", &dir);
                children.push(spawn_command("driver", cmd, &dir).with_context(|| {
                    format!("the driver command {:?} (after --) could not be started", a.driver.join(" "))
                })?);
            }
            PlantRole::ExternalPeer => {
                errln!(
                    "flexjoint launch: waiting up to {} s for an external driver on instance {:?} (docs/DRIVER.md), e.g. python3 examples/python/plant.py --instance {} --config {}",
                    a.driver_timeout,
                    cfg.instance,
                    cfg.instance,
                    config_path.display()
                );
                let t = Instant::now();
                let found =
                    wait_for_driver(&node, &sensor_svc, &mut children, Duration::from_secs_f64(a.driver_timeout));
                waited_for_driver = t.elapsed();
                match found {
                    Ok(p) => {
                        errln!("flexjoint launch: external driver {} connected", p.who);
                        peer = Some(p);
                    }
                    Err(why) => failure = Some(why),
                }
            }
        }
    }

    // Every child is started (with the full affinity mask): now the launcher moves to the logger's
    // CPU, so nothing but the control loop runs on the controller's. Under a non-preemptible kernel
    // (this VM's `preempt=none`) a normal task inside a system call on that CPU would hold off the
    // SCHED_FIFO wake-up until it yields.
    if !a.lockstep {
        let mut pinned = flexjoint_rt::session::RtReport::default();
        flexjoint_rt::session::pin_current_thread(cfg.realtime.logger_cpu, &mut pinned);
        for r in &pinned.refusals {
            errln!("flexjoint launch: WARNING: the launcher stays unpinned: {r}");
        }
    }

    // Supervise.
    let duration = cfg.scenario.duration_s;
    // Real time: the scenario plus start-up; lockstep: at least 20x slower than simulate's speed.
    let deadline = waited_for_driver
        + Duration::from_secs_f64(
            a.wait_remote + if a.lockstep { 60.0 + duration * 2.0 } else { 40.0 + duration * 1.5 },
        );
    let tty = std::io::stdout().is_terminal() && !a.json;
    let mut last_status = Instant::now();
    let mut summary = None;
    let mut interrupted = None;
    let mut plant_gone_at: Option<f64> = None;
    while failure.is_none() {
        while let Ok(Some(s)) = timing_sub.receive() {
            summary = Some(*s);
        }
        while let Ok(Some(e)) = events_sub.receive() {
            if let Some(level) = e.level().filter(|&l| l >= LogLevel::Warning) {
                let tag = level.tag();
                errln!("{}{}: {tag}{}", if tty { "\r\x1b[K" } else { "" }, e.source_str(), e.text_str());
            }
        }
        if let Some(sig) = signals::termination_requested() {
            interrupted = Some(sig);
            break;
        }
        // The plant ends the scenario; the controller follows; the logger waits for our signal.
        let plant = plant_role.name();
        let peer_gone = peer.as_mut().is_some_and(|p| p.poll());
        let plant_done = peer_gone || children.iter().any(|c| c.role == plant && c.status.is_some());
        if plant_done && plant_gone_at.is_none() {
            plant_gone_at = Some(started.elapsed().as_secs_f64());
        }
        let mut all_roles_done = peer_gone || children.iter().any(|c| c.role == plant);
        for c in children.iter_mut() {
            let st = c.poll();
            if c.role == "bridge" {
                if let (Some(s), None) = (st, &bridge_lost) {
                    let lost = format!("{} at t = {:.1} s", describe(s), started.elapsed().as_secs_f64());
                    errln!(
                        "flexjoint launch: WARNING: zenoh bridge {lost}; the run goes on WITHOUT REMOTE ACCESS (see {}/bridge.log)",
                        dir.display()
                    );
                    bridge_lost = Some(lost);
                }
                continue;
            }
            if c.role != "logger" && st.is_none() {
                all_roles_done = false;
            }
            if let (Some(s), "logger", true) = (st, c.role, a.keep_running_without_logger) {
                if logger_lost.is_none() {
                    let lost = format!("logger {} at t = {:.1} s", describe(s), started.elapsed().as_secs_f64());
                    errln!(
                        "flexjoint launch: WARNING: {lost}; the control run goes on WITHOUT A LOG (--keep-running-without-logger); the MCAP keeps its complete chunks"
                    );
                    logger_lost = Some(lost);
                }
                continue;
            }
            match st {
                // A controller that fails after the joint's process ended: that process ended the
                // run without a SHUTDOWN sample (the controller says "plant silent").
                Some(s)
                    if !s.success() && c.role == "controller" && plant_role != PlantRole::PlantSim && plant_done =>
                {
                    failure = Some(format!(
                        "the external driver{} ended at t = {:.1} s without a SHUTDOWN sample; the controller then failed: {}{}",
                        peer.as_ref().map_or(String::new(), |p| format!(" {}", p.who)),
                        plant_gone_at.unwrap_or_default(),
                        describe(s),
                        reason_in_log(&dir, c.role)
                    ))
                }
                Some(s) if !s.success() => {
                    failure = Some(format!("{} failed: {}{}", c.role, describe(s), reason_in_log(&dir, c.role)))
                }
                Some(_) if c.role == "logger" => failure = Some("logger exited before the run ended".to_owned()),
                Some(_) if c.role == "controller" && !plant_done => {
                    // A controller that ends cleanly while the plant still runs left the loop open.
                    std::thread::sleep(Duration::from_millis(300));
                    let plant_runs = match peer.as_mut() {
                        Some(p) => !p.poll(),
                        None => children.iter_mut().find(|c| c.role == plant).is_some_and(|p| p.poll().is_none()),
                    };
                    if plant_runs {
                        failure = Some(format!("controller exited while the {plant} was still running"));
                    }
                    break;
                }
                _ => {}
            }
            if failure.is_some() {
                break;
            }
        }
        if failure.is_some() || all_roles_done {
            break;
        }
        if started.elapsed() > deadline {
            let hung: Vec<&str> = children.iter_mut().filter_map(|c| c.poll().is_none().then_some(c.role)).collect();
            failure = Some(format!(
                "run exceeded its deadline of {:.0} s: {} still running (hung)",
                deadline.as_secs_f64(),
                hung.join(", ")
            ));
            break;
        }
        if last_status.elapsed() >= Duration::from_millis(if tty { 200 } else { 1000 }) {
            print_status(tty, a.json, started.elapsed().as_secs_f64(), duration, a.lockstep, summary.as_ref());
            last_status = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    if tty {
        outln!();
    }
    // Stop in order: controller, plant (their reports written), the bridge (which sends the end
    // of the run with those reports), then the logger after it drained.
    for role in ["controller", plant_role.name(), "bridge", "logger"] {
        if let Some(c) = children.iter_mut().find(|c| c.role == role) {
            c.stop(Duration::from_secs(match role {
                "logger" => 15,
                "bridge" => 10,
                _ => 3,
            }));
        }
    }
    drop((timing_sub, events_sub, sensor_svc, timing_svc, events_svc, node));
    let _ = instance.remove_leftovers();

    // Whatever the supervision loop saw first, every child must have ended cleanly (the logger
    // ends on our SIGTERM with exit 0).
    let mut outcome = Vec::new();
    for c in &children {
        let s = c.status.map_or("not reaped".to_owned(), describe);
        // The network never fails the run: a bridge that ended badly is reported as lost.
        if c.role == "bridge" && !c.status.is_some_and(|st| st.success()) {
            bridge_lost.get_or_insert(format!("ended with {s}"));
        }
        let tolerated = (c.role == "logger" && logger_lost.is_some()) || c.role == "bridge";
        if !tolerated && !c.status.is_some_and(|st| st.success()) {
            failure.get_or_insert(format!("{} failed: {s}{}", c.role, reason_in_log(&dir, c.role)));
        }
        outcome.push((c.role, s));
    }
    if let Some(p) = peer.as_mut() {
        let state = if p.poll() { "ended (not launch's child: its exit status is its own)" } else { "still running" };
        outcome.push(("driver", format!("external {}: {state}", p.who)));
    }
    if let Some(sig) = interrupted {
        failure.get_or_insert(format!("interrupted by signal {sig}"));
    }
    let external = match plant_role {
        PlantRole::PlantSim => None,
        PlantRole::Driver => Some(a.driver.join(" ")),
        PlantRole::ExternalPeer => Some(peer.as_ref().map_or("none connected".to_owned(), |p| p.who.clone())),
    };
    let mut report = super::launch_report::collect(&dir, &cfg, a.lockstep, &outcome, failure.as_deref(), external);
    report.logger_lost = logger_lost;
    report.bridge_lost = bridge_lost;
    if a.json {
        if let Err(e) = super::write_stdout(&format!("{}\n", serde_json::to_string_pretty(&report)?)) {
            errln!(
                "flexjoint launch: {}: the report is lost (the run's files are in {})",
                super::error_chain(&e),
                dir.display()
            );
            // The JSON report is what `--json` was asked for: a script must not read success
            // from a run whose result it never got (issue #25: `> /dev/full` exited 0).
            errln!(
                "flexjoint launch: FAILED: the --json report could not be written to stdout (the run was {})",
                report.verdict.verdict
            );
            return Ok(ExitCode::from(Verdict::Failed.exit_code()));
        }
    } else {
        super::launch_report::print(&report);
    }
    let v = &report.verdict;
    if v.verdict != Verdict::Ok {
        errln!("flexjoint launch: {}", v.summary());
    }
    Ok(ExitCode::from(v.verdict.exit_code()))
}

/// Wait for a driver started by hand: the first publisher of the sensor topic, then watch the
/// process that owns it. The stack's processes started so far must stay alive meanwhile.
fn wait_for_driver(
    node: &services::StackNode,
    sensor_svc: &services::PubSub<flexjoint_common::samples::JointSensorSample>,
    children: &mut [Supervised],
    timeout: Duration,
) -> std::result::Result<ExternalPeer, String> {
    let t = Instant::now();
    loop {
        if let Some(sig) = signals::termination_requested() {
            return Err(format!("interrupted by signal {sig} while waiting for the driver"));
        }
        for c in children.iter_mut() {
            if let Some(s) = c.poll() {
                return Err(format!("{} ended while launch waited for the driver: {}", c.role, describe(s)));
            }
        }
        if let Some((name, pid)) = services::publisher_processes(node, sensor_svc).into_iter().next() {
            let Some(pid) = pid else {
                return Err(format!("the driver's node {name} publishes sensor samples but its pid is unknown"));
            };
            return ExternalPeer::open(&name, pid).map_err(|e| e.to_string());
        }
        if t.elapsed() > timeout {
            return Err(format!(
                "no external driver published sensor samples within {} s (--driver-timeout); start it after launch (docs/DRIVER.md)",
                timeout.as_secs_f64()
            ));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A run directory holds one run: one that is not empty is refused (a previous run's MCAP would be
/// overwritten and its `.hgrm` files attached to this run), and the directory is claimed
/// atomically by creating its `config.toml` with `O_EXCL`, so two launches never share one.
/// Returns the config's path.
fn claim_run_dir(dir: &Path, config_toml: &str) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let refuse = |why: &str| {
        anyhow::Error::from(super::UsageError(format!(
            "run directory {} {why}: choose a new --out (or leave it out: a fresh <date>-<time>-<instance> directory)",
            dir.display()
        )))
    };
    let used = std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))?.next().is_some();
    if used {
        return Err(refuse("is not empty (a previous run's files would be overwritten or mixed into this one)"));
    }
    let path = dir.join("config.toml");
    let mut f = match std::fs::File::options().write(true).create_new(true).open(&path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            return Err(refuse("was just taken by another launch"));
        }
        Err(e) => return Err(e).with_context(|| format!("cannot create {}", path.display())),
    };
    f.write_all(config_toml.as_bytes()).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

/// The live status: one updating line on a terminal, else a plain line per second — on stderr
/// when `--json` keeps stdout for the report.
fn print_status(
    tty: bool,
    json: bool,
    elapsed: f64,
    duration: f64,
    lockstep: bool,
    s: Option<&flexjoint_common::samples::TimingSummary>,
) {
    let body = match (s, lockstep) {
        (_, true) => format!("lockstep run, {elapsed:.1} s elapsed (scenario {duration:.1} s)"),
        (None, false) => {
            format!("{elapsed:5.1} s  waiting for the controller's first timing summary")
        }
        (Some(s), false) => format!(
            "{elapsed:5.1} / {duration:.1} s  cycles {}  wake p99 {:.1} us  max {:.1} us  missed {}  rms e {:.3} Nm",
            s.cycles,
            s.wake_p99_ns as f64 / 1e3,
            s.wake_max_ns as f64 / 1e3,
            s.missed_periods,
            s.rms_e_nm
        ),
    };
    if tty {
        out!("\r\x1b[K{body}");
        let _ = std::io::stdout().flush();
    } else if json {
        errln!("{body}");
    } else {
        outln!("{body}");
    }
}
