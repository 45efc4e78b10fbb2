//! The `flexjoint plant-sim` process: the simulated joint behind the sensor and command topics.
//!
//! # Real-time mode (default): behaves like hardware
//! Physical time is wall time on CLOCK_MONOTONIC, on a grid t_k = t0 + k T. At each tick the plant
//! integrates to t_k, publishes the sensor sample stamped t_k (and the ground truth), and notifies
//! the sensor event. Between ticks it sleeps in `poll(2)` on an absolute `timerfd` and the command
//! event: when a command arrives at t_a it integrates to t_a with the old torque and then switches
//! (zero-order hold from the real arrival time). The loop delay the joint sees is the real one.
//!
//! # Lockstep mode (`--lockstep`): no wall clock
//! Publish sample k, wait for the command answering k, apply it over exactly one period, repeat.
//! The sequence of operations is the one of `flexjoint simulate`, so the joint-torque trace is
//! identical to the last bit.
//!
//! # Start and end
//! The plant waits until the controller (a command publisher) and `wait_subscribers` sensor
//! subscribers are connected, then starts the scenario clock. It ends after `scenario.duration_s`,
//! on SIGINT/SIGTERM, or when a command carries the SHUTDOWN flag; it then publishes one last
//! sample flagged SHUTDOWN so its peers end too.

use flexjoint_common::clock::{NS_PER_S, monotonic_ns};
use flexjoint_common::config::Config;
pub use flexjoint_common::report::{PlantEnd, PlantReport};
use flexjoint_common::report::{PlantTiming, RtSettings, RunMode};
use flexjoint_common::samples::{
    JointSensorSample, LogLevel, MotorCommand, PlantTruth, SampleCheck, SeqGaps, command_flags, sensor_status,
};
use flexjoint_common::signals::termination_requested;
use flexjoint_common::timing::{Percentiles, new_histogram, percentile_table};
use flexjoint_ipc::events::EventLog;
use flexjoint_ipc::services::{self, Instance, PortError, ServiceError, port_qos};
use flexjoint_plant_sim::plant::{CommandWatchdog, PlantSim};
use flexjoint_rt::runner::Grid;
use flexjoint_rt::session::RtSession;
use flexjoint_rt::wakeup::{PeriodicTimer, wait_tick_or_event};
use hdrhistogram::Histogram;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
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
    Service(#[from] ServiceError),
    /// A port could not be created or connected.
    #[error(transparent)]
    Port(#[from] PortError),
    /// The peers did not connect in time.
    #[error("no controller connected within {0} s (is `flexjoint controller` running with the same instance?)")]
    ConnectTimeout(f64),
    /// The controller stopped answering in lockstep mode.
    #[error("controller silent for {0} s in lockstep mode")]
    ControllerSilent(f64),
    /// The timer could not be created.
    #[error("timerfd: {0}")]
    Timer(std::io::Error),
    /// The arm of an `[arm]` config could not be set up (the roles check it first, naming the key).
    #[error("{0}")]
    ArmSetup(String),
}

/// Run the plant process until the scenario ends. Prints a refusal of any real-time setting on
/// stderr at once; the report carries them too.
pub fn run(cfg: &Config, opts: &PlantOptions) -> Result<PlantRun, PlantError> {
    if cfg.arm.is_some() {
        return crate::arm::plant::run(cfg, opts);
    }
    // Before the ports: their shared memory gets locked too.
    let mut rt = if opts.lockstep {
        RtSession::none()
    } else {
        RtSession::start(cfg.realtime.lock_memory, cfg.realtime.cpu_latency_request_us())
    };
    let instance = Instance::for_mode(&cfg.instance, opts.lockstep)?;
    let node = instance.create_node("plant-sim")?;
    let mut log = EventLog::open(&node, "plant-sim")?;
    let sensor_svc = services::open_sensor(&node)?;
    let truth_svc = services::open_plant_truth(&node)?;
    let command_svc = services::open_command(&node)?;
    let sensor_ev = services::open_sensor_event(&node)?;
    let command_ev = services::open_command_event(&node)?;
    let sensor_pub = services::publisher(&sensor_svc, "sensor publisher")?;
    let truth_pub = services::publisher(&truth_svc, "truth publisher")?;
    let command_sub = services::subscriber(&command_svc, "command subscriber", Some(port_qos::LOOP_INPUT))?;
    let notifier = services::notifier(&sensor_ev, "sensor notifier")?;
    let listener = services::listener(&command_ev, "command listener")?;

    if !opts.lockstep {
        rt.enter_loop(cfg.realtime.plant_cpu, (cfg.realtime.plant_priority > 0).then_some(cfg.realtime.plant_priority));
        for r in &rt.report().refusals {
            log.warn(&format!("{r}; timing figures of this run are not real-time figures"));
        }
    }

    wait_for_peers(opts, || services::subscriber_count(&sensor_svc), || services::publisher_count(&command_svc))?;
    // Let the new peers' connections be established before the first sample (else it is lost).
    services::connect(&sensor_pub, "sensor publisher")?;
    services::connect(&truth_pub, "truth publisher")?;

    let mut hist = PlantHistograms { loop_delay: new_histogram(), tick_latency: new_histogram() };
    let ctx = Ports {
        sensor_pub: &sensor_pub,
        truth_pub: &truth_pub,
        command_sub: &command_sub,
        command_svc: &command_svc,
        notifier: &notifier,
        failures: Default::default(),
    };
    let mut plant = PlantSim::new(cfg);
    let mut stats = Stats::default();
    log.info(&format!(
        "scenario started: {} mode, {} s, {}",
        if opts.lockstep { "lockstep" } else { "real-time" },
        cfg.scenario.duration_s,
        if opts.lockstep { "no real-time settings".to_owned() } else { rt.report().to_string() }
    ));
    let end = if opts.lockstep {
        run_lockstep(cfg, opts, &ctx, &listener, &mut plant, &mut stats)?
    } else {
        RealtimePlant { cfg, ports: &ctx, listener: &listener, log: &mut log }.run(&mut plant, &mut stats, &mut hist)?
    };
    // The last sample tells the peers the run is over.
    plant.set_status(sensor_status::SHUTDOWN, true);
    let stamp = monotonic_ns();
    let last = plant.sense(stamp);
    ctx.publish(&last, &plant.truth(stamp));

    if stats.watchdog_trips > 0 {
        log.warn(&format!(
            "command watchdog tripped {} times: zero motor torque while no command came for {:.1} ms (see WATCHDOG_SAFE_TORQUE in the samples)",
            stats.watchdog_trips,
            cfg.plant.command_watchdog_s * 1e3
        ));
    }
    if ctx.failures.get() > 0 {
        log.warn(&format!("{} loans/sends/notifications were refused by iceoryx2 during the run", ctx.failures.get()));
    }
    if stats.commander.foreign > 0 {
        log.warn(&format!(
            "rejected {} commands from a second command publisher while the accepted controller was connected (one actuator, one commander)",
            stats.commander.foreign
        ));
    }
    match &end {
        PlantEnd::SafetyStop(reason) => log.error(&format!("safety stop: {reason}; zero motor torque")),
        other => log.info(&format!(
            "run ended ({other:?}): {} samples, {} commands applied, {} rejected, {} missed ticks",
            stats.published,
            stats.applied,
            plant.rejected_commands(),
            stats.missed_ticks
        )),
    }
    let report = PlantReport {
        mode: RunMode::of(opts.lockstep),
        timing: PlantTiming {
            samples_published: stats.published,
            commands_applied: stats.applied,
            commands_rejected: plant.rejected_commands(),
            publish_failures: ctx.failures.get(),
            missed_ticks: stats.missed_ticks,
            command_seq_gaps: stats.gaps.gaps(),
            loop_delay: Percentiles::of(&hist.loop_delay),
            end,
        },
        commands_from_second_publisher: stats.commander.foreign,
        watchdog_trips: stats.watchdog_trips,
        longest_watchdog_safe_torque_ms: stats.longest_safe_torque_s * 1e3,
        max_abs_applied_torque_nm: stats.max_abs_applied_nm,
        tick_latency: Percentiles::of(&hist.tick_latency),
        rt: if opts.lockstep { RtSettings::lockstep() } else { rt.report().settings() },
    };
    Ok(PlantRun { report, loop_delay: hist.loop_delay, tick_latency: hist.tick_latency })
}

/// Wait for the peers: a command publisher (the controller) and `opts.wait_subscribers` sensor
/// subscribers, or a termination signal.
pub(crate) fn wait_for_peers(
    opts: &PlantOptions,
    sensor_subscribers: impl Fn() -> usize,
    command_publishers: impl Fn() -> usize,
) -> Result<(), PlantError> {
    let deadline = monotonic_ns() + (opts.connect_timeout_s * 1e9) as u64;
    loop {
        if sensor_subscribers() >= opts.wait_subscribers && command_publishers() >= 1 {
            return Ok(());
        }
        if termination_requested().is_some() {
            return Ok(());
        }
        if monotonic_ns() > deadline {
            return Err(PlantError::ConnectTimeout(opts.connect_timeout_s));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

struct Ports<'a> {
    sensor_pub: &'a iceoryx2::port::publisher::Publisher<ipc::Service, JointSensorSample, ()>,
    truth_pub: &'a iceoryx2::port::publisher::Publisher<ipc::Service, PlantTruth, ()>,
    command_sub: &'a iceoryx2::port::subscriber::Subscriber<ipc::Service, MotorCommand, ()>,
    command_svc: &'a services::PubSub<MotorCommand>,
    notifier: &'a iceoryx2::port::notifier::Notifier<ipc::Service>,
    /// Loans, sends and notifications refused so far (a `Cell`: single-threaded, no lock).
    failures: std::cell::Cell<u64>,
}

impl Ports<'_> {
    /// Publish a sensor sample and its ground truth in place (loan API), then wake the controller.
    /// Every refused loan, send or notification is counted (reported as `publish_failures`).
    fn publish(&self, s: &JointSensorSample, truth: &PlantTruth) {
        let failed = u64::from(!send(self.sensor_pub, *s))
            + u64::from(!send(self.truth_pub, *truth))
            + u64::from(self.notifier.notify().is_err());
        self.failures.set(self.failures.get() + failed);
    }
}

/// Loan, write and send one sample; false if iceoryx2 refused the loan or the send.
#[inline]
fn send<T: Copy + std::fmt::Debug + ZeroCopySend>(port: &Publisher<ipc::Service, T, ()>, value: T) -> bool {
    port.loan_uninit().is_ok_and(|x| x.write_payload(value).send().is_ok())
}

/// One actuator, one commander: the plant takes commands from the first publisher it hears and
/// rejects those of any other while that one is connected. When the accepted publisher is gone (a
/// controller restarted after a crash: its dead port is removed when the new node is created),
/// the next publisher is accepted.
#[derive(Debug, Default)]
pub(crate) struct Commander {
    accepted: Option<u128>,
    /// Commands rejected from a second publisher.
    pub(crate) foreign: u64,
}

impl Commander {
    /// Whether a command of `publisher` on `svc` is taken (see the type's docs).
    pub(crate) fn admits<T: std::fmt::Debug + ZeroCopySend>(
        &mut self,
        publisher: u128,
        svc: &services::PubSub<T>,
    ) -> bool {
        match self.accepted {
            Some(a) if a == publisher => true,
            Some(a) if services::has_publisher(svc, a) => {
                self.foreign += 1;
                false
            }
            _ => {
                self.accepted = Some(publisher);
                true
            }
        }
    }
}

#[derive(Debug, Default)]
struct Stats {
    commander: Commander,
    published: u64,
    applied: u64,
    missed_ticks: u64,
    gaps: SeqGaps,
    watchdog_trips: u64,
    longest_safe_torque_s: f64,
    max_abs_applied_nm: f64,
}

/// Samples whose stamps are remembered for the loop delay (a command answering an older one is
/// applied but not timed).
pub(crate) const STAMP_RING: usize = 64;

/// The plant's histograms (ns).
#[derive(Debug)]
struct PlantHistograms {
    /// Command arrival − stamp of the sample it answers.
    loop_delay: Histogram<u64>,
    /// Tick wake-up − tick deadline.
    tick_latency: Histogram<u64>,
}

/// The real-time loop's surroundings: config, ports, the command listener, the log.
struct RealtimePlant<'a> {
    cfg: &'a Config,
    ports: &'a Ports<'a>,
    listener: &'a iceoryx2::port::listener::Listener<ipc::Service>,
    log: &'a mut EventLog,
}

impl RealtimePlant<'_> {
    fn run(
        &mut self,
        plant: &mut PlantSim,
        stats: &mut Stats,
        hist: &mut PlantHistograms,
    ) -> Result<PlantEnd, PlantError> {
        let mut grid = None;
        let end = self.run_on_grid(plant, stats, hist, &mut grid);
        stats.missed_ticks = grid.map_or(0, |g: Grid| g.missed());
        end
    }

    fn run_on_grid(
        &mut self,
        plant: &mut PlantSim,
        stats: &mut Stats,
        hist: &mut PlantHistograms,
        grid_out: &mut Option<Grid>,
    ) -> Result<PlantEnd, PlantError> {
        let (cfg, ports, listener) = (self.cfg, self.ports, self.listener);
        let log = &mut *self.log;
        let (loop_delay, tick_latency) = (&mut hist.loop_delay, &mut hist.tick_latency);
        let period_ns = (cfg.timing.period_s * 1e9).round() as u64;
        let tripped_text = format!(
            "command watchdog: no command for {:.1} ms; zero motor torque until commands resume",
            cfg.plant.command_watchdog_s * 1e3
        );
        // Armed by the first command; acts in simulated time whenever the plant integrates.
        let mut watchdog = CommandWatchdog::new(cfg.plant.command_watchdog_s);
        let cycles = cfg.cycles();
        // SAFETY: the listener outlives this function; its descriptor never changes.
        let event_fd = unsafe { listener.file_descriptor().native_handle() };
        // t0 on a whole millisecond, 2 ms ahead: the first sample is published at t0.
        let t0 = (monotonic_ns() / 1_000_000 + 2) * 1_000_000;
        let timer = PeriodicTimer::new(t0, period_ns).map_err(PlantError::Timer)?;
        let sim_s = |t_ns: u64| (t_ns - t0) as f64 / NS_PER_S as f64;
        // The timer's grid: t_k = t0 + kT; the kernel counts its expirations, the grid serves the
        // newest due tick and counts the ones skipped.
        let grid = grid_out.insert(Grid::after(t0, 0, period_ns, t0 - 1));
        // Stamps of the last samples, by seq, to compute the loop delay of the command answering one.
        let mut stamps = [0u64; STAMP_RING];
        loop {
            let w = wait_tick_or_event(&timer, event_fd);
            if let Some(sig) = termination_requested() {
                return Ok(PlantEnd::Signal(sig));
            }
            if w.event {
                let _ = listener.try_wait(|_| {});
                let arrival = monotonic_ns();
                // Newest command wins; every one is checked and counted.
                let mut newest = None;
                while let Ok(Some(c)) = ports.command_sub.receive() {
                    let publisher = c.header().publisher_id().value();
                    stats.gaps.saw(publisher, c.seq);
                    if !stats.commander.admits(publisher, ports.command_svc) {
                        plant.reject_foreign();
                    } else if c.is_plausible() {
                        newest = Some(*c);
                    } else {
                        plant.apply(&c, 0); // rejected and counted; the applied torque is unchanged
                    }
                }
                if let Some(cmd) = newest {
                    if cmd.flag_bits().has(command_flags::SHUTDOWN) {
                        return Ok(PlantEnd::ControllerShutdown);
                    }
                    if grid.next_ns() > t0 {
                        // Integrate to the arrival instant with the old torque, then switch. After a
                        // stall of this process the watchdog has expired on the way: zero torque
                        // from the last command + its bound, not the old torque through the stall.
                        if watchdog.advance_to(plant, sim_s(arrival.max(grid.next_ns() - period_ns))) {
                            watchdog_tripped(stats, log, &tripped_text);
                        }
                    }
                    let answered_stamp = stamps[(cmd.sensor_seq % STAMP_RING as u64) as usize];
                    let delay = arrival.saturating_sub(answered_stamp);
                    if let Some(t) = watchdog.command(plant, plant.joint().time_s()) {
                        stats.longest_safe_torque_s = stats.longest_safe_torque_s.max(plant.joint().time_s() - t);
                        log.publish_quiet(LogLevel::Info, "commands resumed (watchdog cleared)");
                    }
                    plant.apply(&cmd, delay);
                    if is_timed(&cmd, stats.published) {
                        loop_delay.saturating_record(delay);
                    }
                    stats.applied += 1;
                }
            }
            if w.ticks > 0 {
                let wake = monotonic_ns();
                tick_latency.saturating_record(wake.saturating_sub(grid.next_ns()));
                if grid.index_from(t0) + w.ticks > cycles {
                    return Ok(PlantEnd::ScenarioComplete);
                }
                // Skip and count ticks we woke too late for: the state is still integrated through them.
                let next_tick = grid.take(w.ticks);
                // Command watchdog: with no command for `command_watchdog_s`, zero torque from exactly
                // then (a hardware watchdog's timer), flagged in every sample until commands resume.
                if watchdog.advance_to(plant, sim_s(next_tick)) {
                    watchdog_tripped(stats, log, &tripped_text);
                }
                if let Some(stop) = plant.safety_stop() {
                    return Ok(PlantEnd::SafetyStop(stop.to_string()));
                }
                stats.max_abs_applied_nm = stats.max_abs_applied_nm.max(plant.applied_torque().abs());
                let s = plant.sense(next_tick);
                stamps[(s.seq % STAMP_RING as u64) as usize] = s.stamp_ns;
                ports.publish(&s, &plant.truth(next_tick));
                stats.published += 1;
            }
        }
    }
}

/// Whether a command's loop delay is measured: it must answer one of the last `STAMP_RING`
/// samples published (a `sensor_seq` at or beyond the samples published is bogus), and have been
/// computed from that sample (a stale-sensor zero command repeats the last seq it saw).
fn is_timed(cmd: &MotorCommand, published: u64) -> bool {
    answers_recent_sample(cmd.sensor_seq, cmd.flags, published)
}

/// [`is_timed`] on the fields every command type has (the arm's too).
pub(crate) fn answers_recent_sample(sensor_seq: u64, flags: u64, published: u64) -> bool {
    sensor_seq < published
        && published - sensor_seq <= STAMP_RING as u64
        && !command_flags::Bits(flags).has(command_flags::STALE_SENSOR)
}

/// Count a watchdog trip and publish its `/log` line, formatted before the loop (no formatting,
/// allocation or stderr write on the SCHED_FIFO thread; the count is printed at the end).
fn watchdog_tripped(stats: &mut Stats, log: &mut EventLog, text: &str) {
    stats.watchdog_trips += 1;
    log.publish_quiet(LogLevel::Warning, text);
}

fn run_lockstep(
    cfg: &Config,
    opts: &PlantOptions,
    ports: &Ports<'_>,
    listener: &iceoryx2::port::listener::Listener<ipc::Service>,
    plant: &mut PlantSim,
    stats: &mut Stats,
) -> Result<PlantEnd, PlantError> {
    let period = cfg.timing.period_s;
    for k in 0..cfg.cycles() {
        let stamp = monotonic_ns();
        let s = plant.sense(stamp);
        ports.publish(&s, &plant.truth(stamp));
        stats.published += 1;
        // Wait for the command that answers sample k.
        let since = monotonic_ns();
        let cmd = loop {
            if let Some(sig) = termination_requested() {
                return Ok(PlantEnd::Signal(sig));
            }
            let mut found = None;
            while let Ok(Some(c)) = ports.command_sub.receive() {
                let publisher = c.header().publisher_id().value();
                stats.gaps.saw(publisher, c.seq);
                if !stats.commander.admits(publisher, ports.command_svc) {
                    plant.reject_foreign();
                    continue;
                }
                if c.flag_bits().has(command_flags::SHUTDOWN) {
                    return Ok(PlantEnd::ControllerShutdown);
                }
                if c.sensor_seq == k {
                    found = Some(*c);
                }
            }
            if let Some(c) = found {
                break c;
            }
            if (monotonic_ns() - since) as f64 > opts.connect_timeout_s * 1e9 {
                return Err(PlantError::ControllerSilent(opts.connect_timeout_s));
            }
            let _ = listener.timed_wait(|_| {}, Duration::from_millis(50));
        };
        if plant.apply(&cmd, 0) {
            stats.applied += 1;
        }
        stats.max_abs_applied_nm = stats.max_abs_applied_nm.max(plant.applied_torque().abs());
        plant.advance(period);
        if let Some(stop) = plant.safety_stop() {
            return Ok(PlantEnd::SafetyStop(stop.to_string()));
        }
    }
    Ok(PlantEnd::ScenarioComplete)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_commands_answering_a_recent_published_sample_are_timed() {
        let cmd = |sensor_seq, flags| MotorCommand { sensor_seq, flags, ..Default::default() };
        assert!(is_timed(&cmd(99, 0), 100));
        assert!(is_timed(&cmd(100 - STAMP_RING as u64, 0), 100));
        assert!(!is_timed(&cmd(99 - STAMP_RING as u64, 0), 100), "too old: its stamp was overwritten");
        assert!(!is_timed(&cmd(100, 0), 100), "answers a sample not published yet");
        assert!(!is_timed(&cmd(u64::MAX, 0), 100));
        assert!(!is_timed(&cmd(99, command_flags::STALE_SENSOR), 100), "a stale-sensor command");
    }
}
