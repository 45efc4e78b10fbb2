//! The `flexjoint plant-sim` process: the simulated joints behind the sensor and command topics,
//! for any number of joints (the paper's joint, an arm: `flexjoint_sim::setup::plant`).
//!
//! # Real-time mode (default): behaves like hardware
//! Physical time is wall time on CLOCK_MONOTONIC, on a grid t_k = t0 + k T. At each tick the plant
//! integrates to t_k, publishes the sensor sample stamped t_k (and the ground truth), and notifies
//! the sensor event. Between ticks it sleeps in `poll(2)` on an absolute `timerfd` and the command
//! event: when a command arrives at t_a it integrates to t_a with the old torques, switches (zero-order
//! hold from the real arrival time), and integrates ahead to the next tick with the new torques, so
//! that the tick itself only reads the sensors however long the model takes to integrate. The loop
//! delay the joints see is the real one. Ticks it woke too late for are skipped and counted; the
//! state is integrated through them.
//!
//! # Lockstep mode (`--lockstep`): no wall clock
//! Publish sample k, wait for the command answering k, apply it over exactly one period, repeat.
//! The sequence of operations is the one of `flexjoint simulate`, so the joint-torque trace is
//! identical to the last bit.
//!
//! # The rules for commands, one for every joint count
//! - *One actuator, one commander* ([`SolePublisher`]): commands from a second publisher while the
//!   accepted one is connected are rejected, counted and flagged.
//! - A command from the commander flagged SHUTDOWN ends the run, whatever it carries.
//! - Every other command is checked as it is received: implausible (non-finite, absurd) or for
//!   another number of joints is rejected, counted and flagged `COMMAND_REJECTED`, the previous
//!   torques kept; then, in real time, the newest acceptable command wins.
//! - The command watchdog (`flexjoint_plant_sim::CommandWatchdog`) puts the plant in its safe state
//!   `plant.command_watchdog_s` after the last command, in simulated time.
//!
//! # Start and end
//! The plant waits until the controller (a command publisher) and `wait_subscribers` sensor
//! subscribers are connected, then starts the scenario clock. It ends after `scenario.duration_s`,
//! on SIGINT/SIGTERM, or when a command carries the SHUTDOWN flag; it then publishes one last
//! sample flagged SHUTDOWN so its peers end too.
//!
//! The loops take their clock, the stop signal and their ports as arguments ([`PlantIo`]), so the
//! timing rules (watchdog, skip-and-count, the peer wait) are unit tests on a mock clock below.

use flexjoint_common::clock::NS_PER_S;
use flexjoint_common::config::Config;
pub use flexjoint_common::report::{PlantEnd, PlantReport};
use flexjoint_common::report::{PlantTiming, RtSettings, RunMode};
use flexjoint_common::samples::{
    JointSensorSample, LogLevel, MotorCommand, PlantTruth, SeqGaps, SolePublisher, command_flags, sensor_status,
};
use flexjoint_common::signals::termination_requested;
use flexjoint_common::timing::{Percentiles, new_histogram, percentile_table};
use flexjoint_ipc::events::EventLog;
use flexjoint_ipc::services::{self, Instance, IpcError, port_qos};
use flexjoint_plant_sim::{CommandWatchdog, Plant, PlantModel};
use flexjoint_rt::runner::{Clock, Grid, MonotonicClock};
use flexjoint_rt::session::RtSession;
use flexjoint_rt::wakeup::{PeriodicTimer, Wakeup, lockstep_wait, wait_tick_or_event};
use flexjoint_sim::SetupError;
use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::cell::Cell;
use std::time::Duration;

/// How the plant process runs.
#[derive(Debug, Clone)]
pub struct PlantOptions {
    /// Lockstep instead of real time.
    pub lockstep: bool,
    /// Sensor subscribers to wait for before the scenario starts (controller, logger).
    pub wait_subscribers: usize,
    /// How long to wait for peers before giving up [s] (also: longest silence of the controller
    /// in lockstep mode).
    pub connect_timeout_s: f64,
}

impl Default for PlantOptions {
    fn default() -> Self {
        Self { lockstep: false, wait_subscribers: 1, connect_timeout_s: 30.0 }
    }
}

/// A finished run: the report and the histograms (for `.hgrm` files).
#[derive(Debug)]
pub struct PlantRun {
    /// The report.
    pub report: PlantReport,
    /// Loop delay [ns].
    pub loop_delay: Histogram<u64>,
    /// The plant's own tick wake-up latency [ns].
    pub tick_latency: Histogram<u64>,
}

impl PlantRun {
    /// The report as text.
    pub fn format(&self) -> String {
        let r = &self.report;
        let t = &r.timing;
        let mut s = String::new();
        if r.mode == RunMode::RealTime {
            s += &percentile_table(&[("loop delay", &self.loop_delay), ("plant tick latency", &self.tick_latency)]);
        }
        s += &format!(
            "plant-sim: {} run ended ({:?}): {} samples, {} commands applied, {} rejected, {} missed ticks, {} command seq gaps\n",
            r.mode,
            t.end,
            t.samples_published,
            t.commands_applied,
            t.commands_rejected,
            t.missed_ticks,
            t.command_seq_gaps
        );
        s += &format!("plant-sim: real-time settings: {}\n", r.rt.rt);
        s
    }
}

/// A failure of the plant process.
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    /// iceoryx2 set-up failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The config's plant cannot be built (a check against its URDF failed; names the key).
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// The peers did not connect in time.
    #[error("no controller connected within {0} s (is `flexjoint controller` running with the same instance?)")]
    ConnectTimeout(f64),
    /// The controller stopped answering in lockstep mode.
    #[error("controller silent for {0} s in lockstep mode")]
    ControllerSilent(f64),
    /// The timer could not be created.
    #[error("timerfd: {0}")]
    Timer(std::io::Error),
}

/// Time and the stop signal of a loop, injected: production passes [`MonotonicClock`] and the
/// process's termination flag; the unit tests a mock clock and a scripted signal.
pub struct Env<'a, C: Clock> {
    /// The clock.
    pub clock: &'a C,
    /// Some(signal) once the process was asked to stop.
    pub stop: &'a dyn Fn() -> Option<i32>,
}

/// What the plant's loops need from the world besides the clock: wake-ups, commands in, samples
/// out, the events log. [`Ports`] in production; a scripted controller in the unit tests.
pub trait PlantIo {
    /// Start the ticks: the first at `t0_ns`, then every `period_ns` (absolute).
    fn start_ticks(&mut self, t0_ns: u64, period_ns: u64) -> Result<(), PlantError>;
    /// Block until the next tick or a command event (or a signal: then nothing is set).
    fn wait(&mut self) -> Wakeup;
    /// The next command received, with its publisher's id (clears the command event).
    fn next_command(&mut self) -> Option<(u128, MotorCommand)>;
    /// Whether the command publisher `id` is still connected.
    fn commander_connected(&self, id: u128) -> bool;
    /// Publish a sample and its truth, then wake the controller; refusals are counted.
    fn publish(&mut self, s: &JointSensorSample, t: &PlantTruth);
    /// Lockstep: sleep until a command event or `timeout`.
    fn wait_for_command(&mut self, timeout: Duration);
    /// Publish a `/log` line without printing it (allocation-free, for the loop).
    fn log_quiet(&mut self, level: LogLevel, text: &str);
}

/// Run the plant process until the scenario ends. Prints a refusal of any real-time setting on
/// stderr at once; the report carries them too.
pub fn run(cfg: &Config, opts: &PlantOptions) -> Result<PlantRun, PlantError> {
    // Before the ports: their shared memory gets locked too.
    let mut rt = if opts.lockstep {
        RtSession::none()
    } else {
        RtSession::start(cfg.realtime.lock_memory, cfg.realtime.cpu_latency_request_us())
    };
    let mut plant = flexjoint_sim::setup::plant(cfg)?;
    let instance = Instance::for_mode(&cfg.instance, opts.lockstep)?;
    let mut ports = Ports::open(&instance, opts.lockstep)?;
    if !opts.lockstep {
        rt.enter_loop(cfg.realtime.plant_cpu, (cfg.realtime.plant_priority > 0).then_some(cfg.realtime.plant_priority));
        for r in &rt.report().refusals {
            ports.log.warn(&format!("{r}; timing figures of this run are not real-time figures"));
        }
    }
    let stop = || termination_requested();
    let env = Env { clock: &MonotonicClock, stop: &stop };
    wait_for_peers(
        opts,
        &env,
        || services::subscriber_count(&ports.sensor_svc),
        || services::publisher_count(&ports.command_svc),
    )?;
    // Let the new peers' connections be established before the first sample (else it is lost).
    services::connect(&ports.sensor_pub, "sensor publisher")?;
    services::connect(&ports.truth_pub, "truth publisher")?;

    let mut work = PlantWork::new(cfg, &plant);
    ports.log.info(&format!(
        "scenario started: {} joint{}, {} mode, {} s, {}",
        plant.joints(),
        if plant.joints() == 1 { "" } else { "s" },
        if opts.lockstep { "lockstep" } else { "real-time" },
        cfg.scenario.duration_s,
        if opts.lockstep { "no real-time settings".to_owned() } else { rt.report().to_string() }
    ));
    let end = if opts.lockstep {
        run_lockstep(cfg, opts, &env, &mut ports, &mut plant, &mut work)?
    } else {
        run_realtime(cfg, &env, &mut ports, &mut plant, &mut work)?
    };
    // The last sample tells the peers the run is over.
    plant.set_status(sensor_status::SHUTDOWN, true);
    let stamp = env.clock.now_ns();
    let (last, truth) = plant.observe(stamp);
    ports.publish(last, truth);
    let report = finish(cfg, opts, &mut ports, &plant, &work, end, &rt);
    Ok(PlantRun { report, loop_delay: work.hist.loop_delay, tick_latency: work.hist.tick_latency })
}

/// The end of a run: its events and its report.
fn finish<M: PlantModel>(
    cfg: &Config,
    opts: &PlantOptions,
    ports: &mut Ports,
    plant: &Plant<M>,
    work: &PlantWork,
    end: PlantEnd,
    rt: &RtSession,
) -> PlantReport {
    let (log, s, wd) = (&mut ports.log, &work.stats, &work.watchdog);
    if wd.trips() > 0 {
        log.warn(&format!(
            "command watchdog tripped {} times: the safe state ({}) while no command came for {:.1} ms (see WATCHDOG_SAFE_TORQUE in the samples)",
            wd.trips(),
            plant.safe_state(),
            cfg.plant.command_watchdog_s * 1e3
        ));
    }
    if ports.failures.get() > 0 {
        log.warn(&format!(
            "{} loans/sends/notifications were refused by iceoryx2 during the run",
            ports.failures.get()
        ));
    }
    if s.commander.foreign > 0 {
        log.warn(&format!(
            "rejected {} commands from a second command publisher while the accepted controller was connected (one actuator, one commander)",
            s.commander.foreign
        ));
    }
    match &end {
        PlantEnd::SafetyStop(reason) => log.error(&format!("safety stop: {reason}; zero motor torque")),
        other => log.info(&format!(
            "run ended ({other:?}): {} samples, {} commands applied, {} rejected, {} missed ticks",
            s.published,
            s.applied,
            plant.rejected_commands(),
            s.missed_ticks
        )),
    }
    PlantReport {
        mode: RunMode::of(opts.lockstep),
        timing: PlantTiming {
            samples_published: s.published,
            commands_applied: s.applied,
            commands_rejected: plant.rejected_commands(),
            publish_failures: ports.failures.get(),
            missed_ticks: s.missed_ticks,
            command_seq_gaps: s.gaps.gaps(),
            loop_delay: Percentiles::of(&work.hist.loop_delay),
            end,
        },
        commands_from_second_publisher: s.commander.foreign,
        watchdog_trips: wd.trips(),
        longest_watchdog_safe_torque_ms: wd.longest_safe_state_s() * 1e3,
        max_abs_applied_torque_nm: s.max_abs_applied_nm,
        tick_latency: Percentiles::of(&work.hist.tick_latency),
        rt: if opts.lockstep { RtSettings::lockstep() } else { rt.report().settings() },
    }
}

/// Wait for the peers: a command publisher (the controller) and `opts.wait_subscribers` sensor
/// subscribers, or a termination signal; at most `opts.connect_timeout_s` on `env`'s clock.
pub fn wait_for_peers<C: Clock>(
    opts: &PlantOptions,
    env: &Env<'_, C>,
    sensor_subscribers: impl Fn() -> usize,
    command_publishers: impl Fn() -> usize,
) -> Result<(), PlantError> {
    let deadline = env.clock.now_ns() + (opts.connect_timeout_s * 1e9) as u64;
    loop {
        if sensor_subscribers() >= opts.wait_subscribers && command_publishers() >= 1 {
            return Ok(());
        }
        if (env.stop)().is_some() {
            return Ok(());
        }
        if env.clock.now_ns() > deadline {
            return Err(PlantError::ConnectTimeout(opts.connect_timeout_s));
        }
        env.clock.sleep_until_ns(env.clock.now_ns() + 1_000_000);
    }
}

/// The plant's ports, events log and refusal count.
pub struct Ports {
    sensor_pub: Publisher<ipc::Service, JointSensorSample, ()>,
    truth_pub: Publisher<ipc::Service, PlantTruth, ()>,
    command_sub: Subscriber<ipc::Service, MotorCommand, ()>,
    notifier: Notifier<ipc::Service>,
    /// The command event's listener, in real time only: lockstep polls (`lockstep_wait`).
    listener: Option<Listener<ipc::Service>>,
    timer: Option<PeriodicTimer>,
    /// Loans, sends and notifications refused so far (a `Cell`: single-threaded, no lock).
    failures: Cell<u64>,
    log: EventLog,
    sensor_svc: services::PubSub<JointSensorSample>,
    command_svc: services::PubSub<MotorCommand>,
    _services: (services::PubSub<PlantTruth>, services::EventService, services::EventService),
    _node: services::StackNode,
}

impl Ports {
    /// The plant's node and every port it uses (in lockstep no command listener: the wait polls).
    pub fn open(instance: &Instance, lockstep: bool) -> Result<Self, PlantError> {
        let node = instance.create_node("plant-sim")?;
        let log = EventLog::open(&node, "plant-sim")?;
        let sensor_svc = services::open_sensor(&node)?;
        let truth_svc = services::open_plant_truth(&node)?;
        let command_svc = services::open_command(&node)?;
        let sensor_ev = services::open_sensor_event(&node)?;
        let command_ev = services::open_command_event(&node)?;
        Ok(Self {
            sensor_pub: services::publisher(&sensor_svc, "sensor publisher")?,
            truth_pub: services::publisher(&truth_svc, "truth publisher")?,
            command_sub: services::subscriber(&command_svc, "command subscriber", Some(port_qos::LOOP_INPUT))?,
            notifier: services::notifier(&sensor_ev, "sensor notifier")?,
            listener: if lockstep { None } else { Some(services::listener(&command_ev, "command listener")?) },
            timer: None,
            failures: Cell::new(0),
            log,
            sensor_svc,
            command_svc,
            _services: (truth_svc, sensor_ev, command_ev),
            _node: node,
        })
    }
}

/// Loan, write and send one sample; false if iceoryx2 refused the loan or the send.
#[inline]
fn send<T: Copy + std::fmt::Debug + ZeroCopySend>(port: &Publisher<ipc::Service, T, ()>, value: T) -> bool {
    port.loan_uninit().is_ok_and(|x| x.write_payload(value).send().is_ok())
}

impl PlantIo for Ports {
    fn start_ticks(&mut self, t0_ns: u64, period_ns: u64) -> Result<(), PlantError> {
        self.timer = Some(PeriodicTimer::new(t0_ns, period_ns).map_err(PlantError::Timer)?);
        Ok(())
    }
    fn wait(&mut self) -> Wakeup {
        let (Some(t), Some(listener)) = (&self.timer, &self.listener) else {
            return Wakeup::default();
        };
        // SAFETY: the listener lives as long as `self`; its descriptor never changes.
        let event_fd = unsafe { listener.file_descriptor().native_handle() };
        let w = wait_tick_or_event(t, event_fd);
        if w.event {
            let _ = listener.try_wait(|_| {});
        }
        w
    }
    #[inline]
    fn next_command(&mut self) -> Option<(u128, MotorCommand)> {
        let c = self.command_sub.receive().ok().flatten()?;
        Some((c.header().publisher_id().value(), *c))
    }
    fn commander_connected(&self, id: u128) -> bool {
        services::has_publisher(&self.command_svc, id)
    }
    /// Publish a sensor sample and its ground truth in place (loan API), then wake the controller.
    /// Every refused loan, send or notification is counted (reported as `publish_failures`).
    fn publish(&mut self, s: &JointSensorSample, truth: &PlantTruth) {
        let failed = u64::from(!send(&self.sensor_pub, *s))
            + u64::from(!send(&self.truth_pub, *truth))
            + u64::from(self.notifier.notify().is_err());
        self.failures.set(self.failures.get() + failed);
    }
    fn wait_for_command(&mut self, timeout: Duration) {
        // The controller answers within microseconds: poll for it, no event (`lockstep_wait`).
        lockstep_wait(timeout, || self.command_sub.has_samples().unwrap_or(false));
    }
    fn log_quiet(&mut self, level: LogLevel, text: &str) {
        self.log.publish_quiet(level, text);
    }
}

/// The plant's counters.
#[derive(Debug, Default)]
pub struct Stats {
    /// The one-commander rule and its rejections.
    pub commander: SolePublisher,
    /// Samples published.
    pub published: u64,
    /// Commands applied.
    pub applied: u64,
    /// Ticks skipped.
    pub missed_ticks: u64,
    /// Gaps in the received commands' sequence numbers, per publisher.
    pub gaps: SeqGaps,
    /// Largest |applied motor torque| seen [Nm].
    pub max_abs_applied_nm: f64,
}

/// The plant's histograms (ns).
#[derive(Debug)]
pub struct PlantHistograms {
    /// Command arrival − stamp of the sample it answers.
    pub loop_delay: Histogram<u64>,
    /// Tick wake-up − tick deadline.
    pub tick_latency: Histogram<u64>,
}

/// What the loops feed: counters, the watchdog, histograms, and the watchdog's `/log` line
/// (formatted before the loop: no formatting on the SCHED_FIFO thread).
pub struct PlantWork {
    /// Counters.
    pub stats: Stats,
    /// The command watchdog.
    pub watchdog: CommandWatchdog,
    /// Histograms.
    pub hist: PlantHistograms,
    tripped_text: String,
}

impl PlantWork {
    /// Empty counters and histograms, the watchdog of `cfg`, for `plant` (its safe state in the
    /// watchdog's line).
    pub fn new<M: PlantModel>(cfg: &Config, plant: &Plant<M>) -> Self {
        Self {
            stats: Stats::default(),
            watchdog: CommandWatchdog::new(cfg.plant.command_watchdog_s),
            hist: PlantHistograms { loop_delay: new_histogram(), tick_latency: new_histogram() },
            tripped_text: format!(
                "command watchdog: no command for {:.1} ms; the plant's safe state ({}) until commands resume",
                cfg.plant.command_watchdog_s * 1e3,
                plant.safe_state()
            ),
        }
    }
}

/// Samples whose stamps are remembered for the loop delay (a command answering an older one is
/// applied but not timed).
pub(crate) const STAMP_RING: usize = 64;

/// What one received command is, under the rules of the module docs.
enum Received {
    /// From a second publisher: rejected (counted by the caller).
    Foreign,
    /// The commander's SHUTDOWN.
    Shutdown,
    /// The commander's, and acceptable.
    Good(MotorCommand),
    /// The commander's, implausible or for another joint count: rejected (counted).
    Rejected(MotorCommand),
}

/// Take the next received command through the rules (gaps counted per publisher).
#[inline]
fn next_received<M: PlantModel>(io: &mut impl PlantIo, plant: &mut Plant<M>, stats: &mut Stats) -> Option<Received> {
    let (publisher, c) = io.next_command()?;
    stats.gaps.saw(publisher, c.seq);
    Some(if !stats.commander.admits(publisher, |id| io.commander_connected(id)) {
        plant.reject();
        Received::Foreign
    } else if c.flag_bits().has(command_flags::SHUTDOWN) {
        Received::Shutdown
    } else if plant.accepts(&c) {
        Received::Good(c)
    } else {
        plant.reject();
        Received::Rejected(c)
    })
}

/// The real-time loop: ticks on the timer's grid, commands at their arrival (module docs).
pub fn run_realtime<C: Clock, M: PlantModel>(
    cfg: &Config,
    env: &Env<'_, C>,
    io: &mut impl PlantIo,
    plant: &mut Plant<M>,
    work: &mut PlantWork,
) -> Result<PlantEnd, PlantError> {
    let clock = env.clock;
    let period_ns = (cfg.timing.period_s * 1e9).round() as u64;
    let cycles = cfg.cycles();
    // t0 on a whole millisecond, 2 ms ahead: the first sample is published at t0.
    let t0 = (clock.now_ns() / 1_000_000 + 2) * 1_000_000;
    io.start_ticks(t0, period_ns)?;
    let sim_s = |t_ns: u64| (t_ns - t0) as f64 / NS_PER_S as f64;
    // The timer's grid: t_k = t0 + kT; the kernel counts its expirations, the grid serves the
    // newest due tick and counts the ones skipped.
    let mut grid = Grid::after(t0, 0, period_ns, t0 - 1);
    // Stamps of the last samples, by seq, to compute the loop delay of the command answering one.
    let mut stamps = [0u64; STAMP_RING];
    let PlantWork { stats, watchdog, hist, tripped_text } = work;
    let end = loop {
        let w = io.wait();
        if let Some(sig) = (env.stop)() {
            break PlantEnd::Signal(sig);
        }
        if w.event {
            let arrival = clock.now_ns();
            // Newest acceptable command wins; every one is checked and counted.
            let (mut newest, mut shutdown) = (None, false);
            while let Some(r) = next_received(io, plant, stats) {
                match r {
                    Received::Good(c) => newest = Some(c),
                    Received::Shutdown => shutdown = true,
                    Received::Foreign | Received::Rejected(_) => {}
                }
            }
            if shutdown {
                break PlantEnd::ControllerShutdown;
            }
            if let Some(cmd) = newest {
                if grid.next_ns() > t0 {
                    // Integrate to the arrival instant with the old torques, then switch. After a
                    // stall of this process the watchdog has expired on the way: the safe state
                    // from the last command + its bound, not the old torques through the stall.
                    if watchdog.advance_to(plant, sim_s(arrival.max(grid.next_ns() - period_ns))) {
                        io.log_quiet(LogLevel::Warning, tripped_text);
                    }
                }
                let delay = arrival.saturating_sub(stamps[(cmd.sensor_seq % STAMP_RING as u64) as usize]);
                if watchdog.command(plant, plant.time_s()).is_some() {
                    io.log_quiet(LogLevel::Info, "commands resumed (watchdog cleared)");
                }
                plant.apply(&cmd, delay);
                if answers_recent_sample(cmd.sensor_seq, cmd.flags, stats.published) {
                    hist.loop_delay.saturating_record(delay);
                }
                stats.applied += 1;
                // Integrate ahead to the next tick now, with the command just applied, so that the
                // tick only reads the sensors: otherwise a model that takes a while to integrate
                // (0.25 ms per period for 20 joints) delays every sample, and with it the loop,
                // by that much. Exact unless a second command arrives before the tick (one
                // commander sends one per sample); that one then takes effect at the tick.
                if grid.next_ns() > t0 && watchdog.advance_to(plant, sim_s(grid.next_ns())) {
                    io.log_quiet(LogLevel::Warning, tripped_text);
                }
            }
        }
        if w.ticks > 0 {
            let wake = clock.now_ns();
            hist.tick_latency.saturating_record(wake.saturating_sub(grid.next_ns()));
            if grid.index_from(t0) + w.ticks > cycles {
                break PlantEnd::ScenarioComplete;
            }
            // Skip and count ticks we woke too late for: the state is still integrated through them.
            let next_tick = grid.take(w.ticks);
            // Command watchdog: with no command for `command_watchdog_s`, the safe state from
            // exactly then (a hardware watchdog's timer), flagged in every sample until commands
            // resume.
            if watchdog.advance_to(plant, sim_s(next_tick)) {
                io.log_quiet(LogLevel::Warning, tripped_text);
            }
            if let Some(stop) = plant.safety_stop() {
                break PlantEnd::SafetyStop(stop.to_string());
            }
            stats.max_abs_applied_nm = stats.max_abs_applied_nm.max(plant.max_abs_applied_nm());
            let (s, truth) = plant.observe(next_tick);
            stamps[(s.seq % STAMP_RING as u64) as usize] = s.stamp_ns;
            io.publish(s, truth);
            stats.published += 1;
        }
    };
    stats.missed_ticks = grid.missed();
    Ok(end)
}

/// Whether a command's loop delay is measured: it must answer one of the last `STAMP_RING`
/// samples published (a `sensor_seq` at or beyond the samples published is bogus), and have been
/// computed from that sample (a stale-sensor zero command repeats the last seq it saw).
pub(crate) fn answers_recent_sample(sensor_seq: u64, flags: u64, published: u64) -> bool {
    sensor_seq < published
        && published - sensor_seq <= STAMP_RING as u64
        && !command_flags::Bits(flags).has(command_flags::STALE_SENSOR)
}

/// Lockstep: publish sample k, wait for the command answering k, hold it one period.
pub fn run_lockstep<C: Clock, M: PlantModel>(
    cfg: &Config,
    opts: &PlantOptions,
    env: &Env<'_, C>,
    io: &mut impl PlantIo,
    plant: &mut Plant<M>,
    work: &mut PlantWork,
) -> Result<PlantEnd, PlantError> {
    let period = cfg.timing.period_s;
    let stats = &mut work.stats;
    for k in 0..cfg.cycles() {
        let stamp = env.clock.now_ns();
        let (s, truth) = plant.observe(stamp);
        io.publish(s, truth);
        stats.published += 1;
        // Wait for the command that answers sample k.
        let since = env.clock.now_ns();
        let answer = loop {
            if let Some(sig) = (env.stop)() {
                return Ok(PlantEnd::Signal(sig));
            }
            let mut found = None;
            while let Some(r) = next_received(io, plant, stats) {
                match r {
                    Received::Shutdown => return Ok(PlantEnd::ControllerShutdown),
                    Received::Good(c) | Received::Rejected(c) if c.sensor_seq == k => found = Some(r),
                    _ => {}
                }
            }
            if let Some(r) = found {
                break r;
            }
            if (env.clock.now_ns() - since) as f64 > opts.connect_timeout_s * 1e9 {
                return Err(PlantError::ControllerSilent(opts.connect_timeout_s));
            }
            io.wait_for_command(Duration::from_millis(50));
        };
        // An answer that was rejected (counted as it came) leaves the torques as they were.
        if let Received::Good(c) = answer
            && plant.apply(&c, 0)
        {
            stats.applied += 1;
        }
        stats.max_abs_applied_nm = stats.max_abs_applied_nm.max(plant.max_abs_applied_nm());
        plant.advance(period);
        if let Some(stop) = plant.safety_stop() {
            return Ok(PlantEnd::SafetyStop(stop.to_string()));
        }
    }
    Ok(PlantEnd::ScenarioComplete)
}

/// The plant's timing rules on a mock clock with a scripted controller: no processes, no wall
/// time, every instant exact. Each rule runs for the paper's joint (N = 1) and the 7-joint Panda.
#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::samples::per_joint;
    use flexjoint_rt::runner::MockClock;
    use std::collections::VecDeque;
    use std::path::Path;

    const MS: u64 = 1_000_000;
    /// How long after a sample's stamp the scripted controller's command arrives.
    const ANSWER_NS: u64 = 200_000;

    fn config(joints: usize) -> Config {
        let mut cfg = match joints {
            1 => Config::default(),
            _ => Config::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/panda.toml")).unwrap(),
        };
        cfg.scenario.duration_s = 0.1;
        cfg.scenario.arm_step_joint = None;
        cfg
    }

    /// A scripted controller: answers sample k (holding torques) `ANSWER_NS` after its stamp,
    /// except the samples whose stamp falls in `silent` (an outage); the clock stalls once at
    /// `stall` for `stall_ns`.
    struct Script<'a> {
        clock: &'a MockClock,
        n: usize,
        hold: Vec<f64>,
        ticks: Option<(u64, u64)>,
        next_tick: u64,
        commands: VecDeque<(u64, MotorCommand)>,
        seq: u64,
        silent: std::ops::Range<u64>,
        stall: Option<(u64, u64)>,
        published: Vec<(JointSensorSample, PlantTruth)>,
        /// How long after its stamp each sample was published [ns].
        publish_lag_ns: Vec<u64>,
        logs: Vec<String>,
    }

    impl<'a> Script<'a> {
        fn new(clock: &'a MockClock, hold: Vec<f64>) -> Self {
            Self {
                clock,
                n: hold.len(),
                hold,
                ticks: None,
                next_tick: 0,
                commands: VecDeque::new(),
                seq: 0,
                silent: 0..0,
                stall: None,
                published: Vec::new(),
                publish_lag_ns: Vec::new(),
                logs: Vec::new(),
            }
        }
    }

    impl PlantIo for Script<'_> {
        fn start_ticks(&mut self, t0_ns: u64, period_ns: u64) -> Result<(), PlantError> {
            self.ticks = Some((t0_ns, period_ns));
            self.next_tick = t0_ns;
            Ok(())
        }
        fn wait(&mut self) -> Wakeup {
            let (_, period) = self.ticks.expect("ticks started");
            let command_at = self.commands.front().map_or(u64::MAX, |(at, _)| *at);
            let at = command_at.min(self.next_tick);
            self.clock.sleep_until_ns(at);
            if let Some((from, ns)) = self.stall
                && self.clock.now_ns() >= from
            {
                self.clock.advance(ns); // the process was stopped here
                self.stall = None;
            }
            let now = self.clock.now_ns();
            let mut ticks = 0;
            while self.next_tick <= now {
                ticks += 1;
                self.next_tick += period;
            }
            Wakeup { ticks, event: self.commands.front().is_some_and(|(at, _)| *at <= now) }
        }
        fn next_command(&mut self) -> Option<(u128, MotorCommand)> {
            if self.commands.front().is_some_and(|(at, _)| *at <= self.clock.now_ns()) {
                return self.commands.pop_front().map(|(_, c)| (1, c));
            }
            None
        }
        fn commander_connected(&self, id: u128) -> bool {
            id == 1
        }
        fn publish(&mut self, s: &JointSensorSample, t: &PlantTruth) {
            self.published.push((*s, *t));
            self.publish_lag_ns.push(self.clock.now_ns() - s.stamp_ns);
            if !self.silent.contains(&s.stamp_ns) && !s.status_bits().has(sensor_status::SHUTDOWN) {
                let c = MotorCommand {
                    seq: self.seq,
                    sensor_seq: s.seq,
                    joint_count: self.n as u64,
                    tau_m_nm: per_joint(&self.hold),
                    ..Default::default()
                };
                self.seq += 1;
                self.commands.push_back((s.stamp_ns + ANSWER_NS, c));
            }
        }
        fn wait_for_command(&mut self, _timeout: Duration) {}
        fn log_quiet(&mut self, _level: LogLevel, text: &str) {
            self.logs.push(text.to_owned());
        }
    }

    struct Outcome {
        end: PlantEnd,
        published: Vec<(JointSensorSample, PlantTruth)>,
        work: PlantWork,
        t0: u64,
        logs: Vec<String>,
    }

    /// Run the real-time loop of `joints` joints with the controller silent over `silent` (ms
    /// after t0) and a stall of `stall_ns` at `stall_at_ms`.
    fn run_rt(joints: usize, silent_ms: std::ops::Range<u64>, stall: Option<(u64, u64)>) -> Outcome {
        let cfg = config(joints);
        let mut plant = flexjoint_sim::setup::plant(&cfg).unwrap();
        // Hold the torques the plant starts with (an arm: gravity / n; the paper's joint: zero).
        let hold: Vec<f64> = plant.truth(0).tau_m_applied_nm[..joints].to_vec();
        let clock = MockClock::new(1_000 * MS + 300_000);
        let t0 = (clock.now_ns() / MS + 2) * MS;
        let mut io = Script::new(&clock, hold);
        io.silent = t0 + silent_ms.start * MS..t0 + silent_ms.end * MS;
        io.stall = stall.map(|(at_ms, ns)| (t0 + at_ms * MS, ns));
        let mut work = PlantWork::new(&cfg, &plant);
        let never = || None;
        let env = Env { clock: &clock, stop: &never };
        let end = run_realtime(&cfg, &env, &mut io, &mut plant, &mut work).unwrap();
        Outcome { end, published: io.published, work, t0, logs: io.logs }
    }

    #[test]
    fn the_watchdog_enters_the_safe_state_at_its_bound_in_simulated_time_and_commands_clear_it() {
        for joints in [1, 7] {
            // No command answers the samples of 20 ms <= t < 40 ms.
            let out = run_rt(joints, 20..40, None);
            assert_eq!(out.end, PlantEnd::ScenarioComplete, "N = {joints}");
            let flagged: Vec<u64> = out
                .published
                .iter()
                .filter(|(s, _)| s.status_bits().has(sensor_status::WATCHDOG_SAFE_TORQUE))
                .map(|(s, _)| s.seq)
                .collect();
            // The last command answers sample 19 (at 19.2 ms): the bound runs out at 24.2 ms, so
            // samples 25 ..= 40 are flagged; sample 40's command (40.2 ms) clears it.
            assert_eq!(flagged, (25..=40).collect::<Vec<_>>(), "N = {joints}");
            assert_eq!(out.work.watchdog.trips(), 1, "N = {joints}");
            assert!(
                (out.work.watchdog.longest_safe_state_s() - 0.016).abs() < 1e-9,
                "N = {joints}: {}",
                out.work.watchdog.longest_safe_state_s()
            );
            let (_, truth) = &out.published[30];
            if joints == 1 {
                assert_eq!(truth.tau_m_applied_nm[0], 0.0, "the paper's joint: zero torque");
            } else {
                assert!(truth.theta_m_rate_rad_s[..joints].iter().all(|&v| v == 0.0), "an arm: the motors braked");
                assert!(truth.tau_m_applied_nm[..joints].iter().all(|&t| t == 0.0));
            }
            assert!(
                out.logs.iter().any(|l| l.starts_with("command watchdog"))
                    && out.logs.iter().any(|l| l.contains("cleared"))
            );
            let after = &out.published[45].1;
            assert_eq!(
                after.tau_m_applied_nm[..joints],
                out.published[10].1.tau_m_applied_nm[..joints],
                "N = {joints}: commands apply again"
            );
        }
    }

    #[test]
    fn ticks_woken_too_late_for_are_skipped_counted_and_integrated_through() {
        for joints in [1, 7] {
            // The process stops for 3.5 ms as tick 10 comes: it wakes at 13.5 ms.
            let out = run_rt(joints, 0..0, Some((10, 3_500_000)));
            assert_eq!(out.end, PlantEnd::ScenarioComplete, "N = {joints}");
            assert_eq!(out.work.stats.missed_ticks, 3, "N = {joints}");
            let stamps: Vec<u64> = out.published.iter().map(|(s, _)| s.stamp_ns).collect();
            let jump = stamps.windows(2).position(|w| w[1] - w[0] != MS).expect("a jump");
            assert_eq!(
                (stamps[jump] - out.t0, stamps[jump + 1] - out.t0),
                (9 * MS, 13 * MS),
                "N = {joints}: {stamps:?}"
            );
            // Plant time follows the grid through the stall: sample 13's sim time is 13 ms.
            assert!((out.published[jump + 1].0.sim_time_s - 0.013).abs() < 1e-9);
            assert_eq!(out.published.len() as u64, 100 - 3, "N = {joints}: every other tick published");
            assert_eq!(out.work.watchdog.trips(), 0, "a 3.5 ms stall is inside the 5 ms bound");
        }
    }

    #[test]
    fn the_peer_wait_ends_when_both_peers_are_there_on_a_signal_or_at_the_timeout() {
        for joints in [1, 7] {
            let _ = joints; // the wait is the same for every plant; run for both as the rule says
            let opts = PlantOptions { wait_subscribers: 2, connect_timeout_s: 0.5, ..Default::default() };
            let clock = MockClock::new(0);
            let never = || None;
            let env = Env { clock: &clock, stop: &never };
            // The subscribers come at 120 ms, the controller at 300 ms.
            let subs = || if clock.now_ns() >= 120 * MS { 2 } else { 1 };
            let pubs = || usize::from(clock.now_ns() >= 300 * MS);
            wait_for_peers(&opts, &env, subs, pubs).unwrap();
            assert!((300 * MS..302 * MS).contains(&clock.now_ns()), "{}", clock.now_ns());
            // Never: the timeout, on the clock.
            let clock = MockClock::new(0);
            let env = Env { clock: &clock, stop: &never };
            assert!(matches!(wait_for_peers(&opts, &env, || 2, || 0), Err(PlantError::ConnectTimeout(s)) if s == 0.5));
            assert!(clock.now_ns() > 500 * MS && clock.now_ns() < 502 * MS);
            // A signal ends the wait at once.
            let clock = MockClock::new(0);
            let sig = || Some(15);
            let env = Env { clock: &clock, stop: &sig };
            wait_for_peers(&opts, &env, || 0, || 0).unwrap();
            assert_eq!(clock.now_ns(), 0);
        }
    }

    #[test]
    fn a_second_commander_and_an_implausible_command_are_rejected_counted_and_the_torques_kept() {
        for joints in [1, 7] {
            let cfg = config(joints);
            let mut plant = flexjoint_sim::setup::plant(&cfg).unwrap();
            let mut stats = Stats::default();
            let clock = MockClock::new(0);
            let mut io = Script::new(&clock, vec![0.0; joints]);
            io.ticks = Some((0, MS));
            let good = MotorCommand {
                seq: 0,
                joint_count: joints as u64,
                tau_m_nm: per_joint(&vec![0.01; joints]),
                ..Default::default()
            };
            io.commands.push_back((0, good));
            let bad = MotorCommand { seq: 1, tau_m_nm: per_joint(&[f64::NAN]), ..good };
            io.commands.push_back((0, bad));
            let wrong_count = MotorCommand { seq: 2, joint_count: joints as u64 + 1, ..good };
            io.commands.push_back((0, wrong_count));
            let mut kinds = Vec::new();
            while let Some(r) = next_received(&mut io, &mut plant, &mut stats) {
                kinds.push(match r {
                    Received::Good(_) => "good",
                    Received::Rejected(_) => "rejected",
                    Received::Foreign => "foreign",
                    Received::Shutdown => "shutdown",
                });
            }
            assert_eq!(kinds, ["good", "rejected", "rejected"], "N = {joints}");
            assert_eq!(plant.rejected_commands(), 2);
            // A second publisher while the first is connected.
            let mut c = SolePublisher::default();
            assert!(c.admits(1, |_| true));
            assert!(!c.admits(2, |id| id == 1));
            assert!(c.admits(2, |_| false), "the first is gone: the next is accepted");
            assert_eq!(c.foreign, 1);
        }
    }

    #[test]
    fn only_commands_answering_a_recent_published_sample_are_timed() {
        assert!(answers_recent_sample(99, 0, 100));
        assert!(answers_recent_sample(100 - STAMP_RING as u64, 0, 100));
        assert!(!answers_recent_sample(99 - STAMP_RING as u64, 0, 100), "too old: its stamp was overwritten");
        assert!(!answers_recent_sample(100, 0, 100), "answers a sample not published yet");
        assert!(!answers_recent_sample(u64::MAX, 0, 100));
        assert!(!answers_recent_sample(99, command_flags::STALE_SENSOR, 100), "a stale-sensor command");
    }

    /// A model that takes `cost` of wall time per simulated second to integrate (a 20-joint arm
    /// takes ~0.25 ms per 1 ms period): the mock clock runs on while it computes.
    struct Slow<'a, M> {
        model: M,
        clock: &'a MockClock,
        cost: f64,
    }

    impl<M: PlantModel> PlantModel for Slow<'_, M> {
        fn joints(&self) -> usize {
            self.model.joints()
        }
        fn time_s(&self) -> f64 {
            self.model.time_s()
        }
        fn read_sensors(&mut self, s: &mut JointSensorSample) {
            self.model.read_sensors(s)
        }
        fn read_truth(&mut self, t: &mut PlantTruth) {
            self.model.read_truth(t)
        }
        fn apply(&mut self, tau_m_nm: &[f64]) {
            self.model.apply(tau_m_nm)
        }
        fn engage_safe_state(&mut self) {
            self.model.engage_safe_state()
        }
        fn safe_state(&self) -> &'static str {
            self.model.safe_state()
        }
        fn advance(&mut self, dt_s: f64) {
            self.clock.advance((dt_s * self.cost * 1e9).round() as u64);
            self.model.advance(dt_s)
        }
        fn safety_stop(&self) -> Option<flexjoint_plant_sim::SafetyStop> {
            self.model.safety_stop()
        }
        fn max_abs_applied_nm(&self) -> f64 {
            self.model.max_abs_applied_nm()
        }
    }

    #[test]
    fn a_slow_model_integrates_after_the_command_so_samples_leave_on_their_tick() {
        for joints in [1, 7] {
            let cfg = config(joints);
            let clock = MockClock::new(1_000 * MS + 300_000);
            let hold: Vec<f64> =
                flexjoint_sim::setup::plant(&cfg).unwrap().truth(0).tau_m_applied_nm[..joints].to_vec();
            let inner = flexjoint_sim::setup::plant_model(&cfg).unwrap();
            // 0.3 ms of computation per simulated ms: the 0.8 ms from a command (at 0.2 ms) to the
            // next tick costs 0.24 ms, done before that tick comes.
            let mut plant = Plant::new(Slow { model: inner, clock: &clock, cost: 0.3 });
            let mut io = Script::new(&clock, hold);
            let mut work = PlantWork::new(&cfg, &plant);
            let never = || None;
            let env = Env { clock: &clock, stop: &never };
            let end = run_realtime(&cfg, &env, &mut io, &mut plant, &mut work).unwrap();
            assert_eq!(end, PlantEnd::ScenarioComplete, "N = {joints}");
            assert_eq!(io.published.len(), 100, "N = {joints}");
            assert_eq!(work.stats.missed_ticks, 0);
            // Every sample is published at its tick: the tick reads the sensors, it integrates
            // nothing (before, each sample left 0.24 ms late, and the loop delay grew by that).
            assert!(io.publish_lag_ns.iter().all(|&l| l == 0), "N = {joints}: {:?}", &io.publish_lag_ns[..5]);
            // ... and the plant's time at each sample is still the sample's grid time.
            for (k, (s, _)) in io.published.iter().enumerate() {
                assert!((s.sim_time_s - k as f64 * 1e-3).abs() < 1e-12, "N = {joints}: sample {k} at {}", s.sim_time_s);
            }
            assert_eq!(work.watchdog.trips(), 0);
        }
    }
}
