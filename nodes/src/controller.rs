//! The `flexjoint controller` process: the 1 kHz torque loop.
//!
//! # Real-time mode (default)
//! Set-up, in this order: `mlockall` and the CPU latency (PM QoS) request, held for the whole run
//! → iceoryx2 node and every port (their shared memory is then locked) → histograms, trace buffer
//! and metric accumulators (all allocation happens here) → the companion thread (on the logger's
//! CPU, normal priority: the live timing summary and parameter changes; see [`crate::controller::companion`])
//! → pin the loop thread to its
//! CPU → SCHED_FIFO → prefault the stack ([`RtSession`]). A refused setting is printed on stderr
//! at once and kept in the report. Then the loop, on the plant's grid: the first sensor sample
//! fixes t0; the controller wakes at t_k + phase offset with `clock_nanosleep(TIMER_ABSTIME)`,
//! takes the newest sensor sample, runs [`ControlCycle::run`], publishes the command in place
//! (loan API) and notifies the plant, publishes its state, records timing, and sleeps to the next
//! absolute deadline. A cycle that overruns skips the missed periods and counts them (no catch-up
//! burst). Nothing in the cycle locks, logs, prints, does file I/O or computes percentiles; a
//! failed loan, send or notify is counted (`publish_failures`) and reported at the end.
//!
//! Allocation: the cycle's own code allocates nothing; iceoryx2 0.10's `loan_uninit` allocates
//! one small `Rc` per loaned sample (two per cycle: command and state, plus one per second for the
//! timing summary the companion computed, and one per live parameter change it hands over). `tests/cycle_allocations.rs` counts both and checks that they are equal.
//!
//! # Lockstep mode (`--lockstep`)
//! Wait for the sensor event, answer every sample in order, never look at the clock.

pub mod companion;

use companion::{CompanionLink, CycleRecord, ToCompanion, ToLoop};
use flexjoint_common::clock::{monotonic_ns, sleep_until_ns};
use flexjoint_common::config::Config;
use flexjoint_common::metrics::{TrackingAccumulator, TrackingMetrics};
use flexjoint_common::samples::{
    ControllerState, JointSensorSample, MotorCommand, ParameterReply, ParameterRequest, ParameterState, SampleCheck,
    SeqGaps, TimingSummary, command_flags, param_status, sensor_status,
};
use flexjoint_common::signals::termination_requested;
use flexjoint_common::timing::{Percentiles, new_histogram, percentile_table};
use flexjoint_controller::cycle::ControlCycle;
use flexjoint_ipc::events::EventLog;
use flexjoint_ipc::services::{self, Instance, ServiceError};
use flexjoint_rt::session::{CpuLatencyState, RtSession};
use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use std::cell::Cell;
use std::time::Duration;

/// Hooks around each cycle's body (wake → everything published). Production uses [`NoProbe`]
/// (empty, inlined away); the allocation test counts allocations with it.
pub trait CycleProbe {
    /// Called right after the wake-up.
    fn begin(&mut self) {}
    /// Called before sleeping again; `loans` = samples loaned from iceoryx2 in this cycle.
    fn end(&mut self, _loans: u64) {}
}

/// The probe that does nothing.
#[derive(Debug, Default)]
pub struct NoProbe;
impl CycleProbe for NoProbe {}

/// How the controller process runs.
#[derive(Debug, Clone)]
pub struct ControllerOptions {
    /// Lockstep instead of real time.
    pub lockstep: bool,
    /// How long to wait for the plant's first sample, and the longest silence tolerated [s].
    pub connect_timeout_s: f64,
    /// Keep every cycle's [`ControllerState`] for the report (bounded by the scenario length).
    pub trace: bool,
    /// Stop after this many cycles (tests); None = until the plant ends the run.
    pub max_cycles: Option<u64>,
}

impl Default for ControllerOptions {
    fn default() -> Self {
        Self { lockstep: false, connect_timeout_s: 30.0, trace: false, max_cycles: None }
    }
}

/// Why the run ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerEnd {
    /// The plant's last sample carried SHUTDOWN (scenario over, or the plant was stopped).
    PlantShutdown,
    /// A termination signal arrived (its number); a SHUTDOWN command was sent to the plant.
    Signal(i32),
    /// `max_cycles` reached.
    CycleLimit,
    /// The plant stopped publishing mid-run without a SHUTDOWN sample, for this many seconds
    /// (it died or hangs); the controller commanded zero torque meanwhile. A failed run.
    PlantSilent(f64),
}

/// The loop's histograms (ns).
#[derive(Debug, Clone)]
pub struct LoopHistograms {
    /// Actual wake − deadline.
    pub wake_latency: Histogram<u64>,
    /// Wake − previous wake.
    pub period: Histogram<u64>,
    /// Wake → command published.
    pub exec: Histogram<u64>,
    /// Command publish − stamp of the sensor sample used.
    pub sensor_age: Histogram<u64>,
}

impl LoopHistograms {
    fn new() -> Self {
        Self {
            wake_latency: new_histogram(),
            period: new_histogram(),
            exec: new_histogram(),
            sensor_age: new_histogram(),
        }
    }
    /// The percentile table of all four.
    pub fn table(&self) -> String {
        percentile_table(&[
            ("wake-up latency", &self.wake_latency),
            ("period", &self.period),
            ("execution time", &self.exec),
            ("sensor age", &self.sensor_age),
        ])
    }
}

/// What the controller reports at exit.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ControllerReport {
    /// "real-time" or "lockstep".
    pub mode: &'static str,
    /// Why it ended.
    pub end: ControllerEnd,
    /// Control mode.
    pub control_mode: String,
    /// Cycles run.
    pub cycles: u64,
    /// Commands published (taken by iceoryx2; a computed command whose loan or send failed is in
    /// `publish_failures` instead).
    pub commands: u64,
    /// Periods skipped because a cycle (or a wake-up) was late.
    pub missed_periods: u64,
    /// Cycles whose execution time exceeded one period.
    pub overruns: u64,
    /// Wake-ups with no new sensor sample even after the wait window (no command sent).
    pub cycles_without_new_sample: u64,
    /// Samples that arrived after the wake-up, inside the wait window (the plant was late).
    pub late_samples: u64,
    /// Cycles that commanded zero torque because the sensor was stale (`sensor_timeout_s`).
    pub stale_cycles: u64,
    /// Gaps in the received sensor sequence numbers.
    pub sensor_seq_gaps: u64,
    /// Sensor samples rejected as implausible.
    pub rejected_samples: u64,
    /// Loans, sends or notifications that iceoryx2 refused inside the loop (0 in a healthy run).
    pub publish_failures: u64,
    /// Per-cycle records the companion thread fell too far behind to take (live view only;
    /// the histograms of this report are complete).
    pub summary_records_dropped: u64,
    /// Wake-up latency [ns].
    pub wake_latency: Percentiles,
    /// Period [ns].
    pub period: Percentiles,
    /// Execution time [ns].
    pub exec: Percentiles,
    /// Sensor age [ns].
    pub sensor_age: Percentiles,
    /// Tracking metrics (same definitions as `flexjoint simulate`).
    pub metrics: TrackingMetrics,
    /// Scheduling obtained, in words.
    pub rt: String,
    /// Whether SCHED_FIFO was obtained.
    pub fifo: bool,
    /// Whether the thread was pinned.
    pub pinned: bool,
    /// Whether memory is locked.
    pub memory_locked: bool,
    /// The CPU latency (PM QoS) request held for the run.
    pub cpu_latency: CpuLatencyState,
    /// Settings refused by the OS (empty = all granted).
    pub rt_refusals: Vec<String>,
    /// Linux thread id of the loop.
    pub tid: i64,
}

/// A finished run: report, histograms, trace.
#[derive(Debug)]
pub struct ControllerRun {
    /// The report.
    pub report: ControllerReport,
    /// The histograms (for `.hgrm` files).
    pub histograms: LoopHistograms,
    /// One state per cycle if `trace` was asked for.
    pub trace: Vec<ControllerState>,
}

/// A failure of the controller process.
#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    /// iceoryx2 set-up failed.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// A port could not be created.
    #[error("iceoryx2 port error: {0}")]
    Port(String),
    /// No sensor sample arrived in time.
    #[error("no sensor sample within {0} s (is `flexjoint plant-sim` running with the same instance?)")]
    NoPlant(f64),
    /// Another process already commands this instance's actuator.
    #[error(
        "instance {instance:?} already has a commander: {owners}; one actuator, one commander — stop it first or choose another --instance"
    )]
    SecondCommander {
        /// The instance.
        instance: String,
        /// Who publishes commands now (`controller (pid N)`).
        owners: String,
    },
}

fn port<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> ControllerError {
    move |e| ControllerError::Port(format!("{what}: {e:?}"))
}

/// The services behind [`Ports`], kept alive with them.
struct Services {
    _data: (services::PubSub<JointSensorSample>, services::PubSub<MotorCommand>, services::PubSub<ControllerState>),
    _timing: services::PubSub<TimingSummary>,
    _events: (services::EventService, services::EventService),
    _params: (services::PubSub<ParameterRequest>, services::PubSub<ParameterReply>, services::PubSub<ParameterState>),
}

/// The controller's ports (also the responder of `bench ipc`, so it measures these very ports).
pub struct Ports {
    /// The sensor subscriber.
    pub sensor_sub: Subscriber<ipc::Service, JointSensorSample, ()>,
    command_pub: Publisher<ipc::Service, MotorCommand, ()>,
    state_pub: Publisher<ipc::Service, ControllerState, ()>,
    timing_pub: Publisher<ipc::Service, TimingSummary, ()>,
    notifier: Notifier<ipc::Service>,
    /// The sensor event listener.
    pub listener: Listener<ipc::Service>,
    param_requests: Subscriber<ipc::Service, ParameterRequest, ()>,
    param_replies: Publisher<ipc::Service, ParameterReply, ()>,
    param_state: Publisher<ipc::Service, ParameterState, ()>,
    /// Loans, sends and notifications refused so far (a `Cell`: single-threaded, no lock).
    failures: Cell<u64>,
    /// Motor commands iceoryx2 took (computed ones whose loan or send failed are not counted).
    commands_published: Cell<u64>,
    // The services must outlive the ports.
    _services: Services,
    _node: services::StackNode,
}

impl Ports {
    /// Open the controller's node and every port it uses, refusing a second commander.
    pub fn open(instance: &Instance) -> Result<(Self, EventLog), ControllerError> {
        let node = instance.create_node("controller")?;
        let log = EventLog::open(&node, "controller")?;
        let sensor = services::open_sensor(&node)?;
        let command = services::open_command(&node)?;
        // One actuator, one commander: refuse to start next to a live command publisher (a dead
        // one's port was removed when our node was created).
        if services::publisher_count(&command) > 0 {
            let owners = services::publisher_owners(&node, &command).join(", ");
            return Err(ControllerError::SecondCommander { instance: instance.name().to_owned(), owners });
        }
        let state = services::open_controller_state(&node)?;
        let timing = services::open_controller_timing(&node)?;
        let sensor_ev = services::open_sensor_event(&node)?;
        let command_ev = services::open_command_event(&node)?;
        let requests = services::open_parameter_requests(&node)?;
        let replies = services::open_parameter_replies(&node)?;
        let params = services::open_parameter_state(&node)?;
        let ports = Self {
            sensor_sub: sensor.subscriber_builder().buffer_size(16).create().map_err(port("sensor subscriber"))?,
            command_pub: command
                .publisher_builder()
                .max_loaned_samples(1)
                .create()
                .map_err(port("command publisher"))?,
            state_pub: state.publisher_builder().max_loaned_samples(1).create().map_err(port("state publisher"))?,
            timing_pub: timing.publisher_builder().max_loaned_samples(1).create().map_err(port("timing publisher"))?,
            notifier: command_ev.notifier_builder().create().map_err(port("command notifier"))?,
            listener: sensor_ev.listener_builder().create().map_err(port("sensor listener"))?,
            param_requests: requests.subscriber_builder().create().map_err(port("parameter request subscriber"))?,
            param_replies: replies
                .publisher_builder()
                .max_loaned_samples(1)
                .create()
                .map_err(port("parameter reply publisher"))?,
            param_state: params
                .publisher_builder()
                .max_loaned_samples(1)
                .create()
                .map_err(port("parameter state publisher"))?,
            failures: Cell::new(0),
            commands_published: Cell::new(0),
            _services: Services {
                _data: (sensor, command, state),
                _timing: timing,
                _events: (sensor_ev, command_ev),
                _params: (requests, replies, params),
            },
            _node: node,
        };
        Ok((ports, log))
    }

    /// Connect to the peers' ports now (the plant's subscriber and listener, the logger's
    /// subscribers): iceoryx2 otherwise connects lazily inside the first `send`/`notify`, which
    /// maps shared memory and allocates (measured: ~180 allocations in the first cycle). A peer
    /// that appears later is connected lazily, in the cycle where it first receives.
    fn connect_peers(&self) {
        let _ = self.command_pub.update_connections();
        let _ = self.state_pub.update_connections();
        let _ = self.timing_pub.update_connections();
        let _ = self.param_state.update_connections();
        let _ = self.notifier.update_connections();
    }

    /// The sensor listener's descriptor (readable when the plant notified).
    pub fn sensor_event_fd(&self) -> libc::c_int {
        // SAFETY: the listener lives as long as `self`; its descriptor never changes.
        unsafe { self.listener.file_descriptor().native_handle() }
    }

    /// Publish command and state in place; returns the number of loans taken. Every refused
    /// loan, send or notification is counted ([`Ports::failures`]).
    #[inline]
    pub fn publish(&self, cmd: &MotorCommand, state: &ControllerState) -> u64 {
        let failed_before = self.failures.get();
        let mut loans = self.send(&self.command_pub, *cmd);
        if self.failures.get() == failed_before {
            self.commands_published.set(self.commands_published.get() + 1);
        }
        if self.notifier.notify().is_err() {
            self.fail();
        }
        loans += self.send(&self.state_pub, *state);
        loans
    }

    /// Loan, write, send one sample; returns the loans taken (0 or 1).
    #[inline]
    fn send<T: Copy + std::fmt::Debug + ZeroCopySend>(&self, port: &Publisher<ipc::Service, T, ()>, value: T) -> u64 {
        match port.loan_uninit() {
            Ok(s) => {
                if s.write_payload(value).send().is_err() {
                    self.fail();
                }
                1
            }
            Err(_) => {
                self.fail();
                0
            }
        }
    }

    #[inline]
    fn fail(&self) {
        self.failures.set(self.failures.get() + 1);
    }

    /// Loans, sends and notifications refused so far.
    pub fn failures(&self) -> u64 {
        self.failures.get()
    }
}

/// Run the controller process until the plant ends the run (or a signal, or `max_cycles`).
pub fn run(
    cfg: &Config,
    opts: &ControllerOptions,
    probe: &mut impl CycleProbe,
) -> Result<ControllerRun, ControllerError> {
    let mut rt = if opts.lockstep {
        RtSession::none()
    } else {
        RtSession::start(cfg.realtime.lock_memory, cfg.realtime.cpu_latency_request_us())
    };
    let instance = Instance::for_mode(&cfg.instance, opts.lockstep)?;
    let (ports, mut log) = Ports::open(&instance)?;
    let mut hist = LoopHistograms::new();
    let mut cycle = ControlCycle::new(cfg);
    let mut metrics = TrackingAccumulator::for_run(cfg);
    let mut trace = Vec::with_capacity(if opts.trace { cfg.cycles() as usize + 16 } else { 0 });
    // SAFETY: gettid has no preconditions.
    let tid = unsafe { libc::gettid() } as i64;
    let mut companion = None;
    if !opts.lockstep {
        // Spawned before the loop thread is pinned and raised: the companion keeps normal priority.
        match companion::spawn(cfg, cfg.realtime.logger_cpu, 1_000_000_000) {
            Ok((link, thread)) => {
                for r in &thread.rt.refusals {
                    log.warn(&format!("companion thread: {r}"));
                }
                companion = Some((link, thread));
            }
            Err(e) => log
                .warn(&format!("no companion thread ({e}): no live /controller/timing and no live parameter changes")),
        }
        rt.enter_loop(cfg.realtime.controller_cpu, Some(cfg.realtime.controller_priority));
        for r in &rt.report().refusals {
            log.warn(&format!("{r}; timing figures of this run are not real-time figures"));
        }
        log.info(&format!("loop thread tid {tid}: {}", rt.report()));
    } else {
        log.info(&format!("lockstep mode, {}", cfg.controller.mode));
    }
    let mut st = LoopState::default();
    let end = if opts.lockstep {
        lockstep_loop(opts, &ports, &mut cycle, &mut metrics, &mut trace, &mut st, probe)?
    } else {
        let mut lp = RealtimeLoop {
            cfg,
            opts,
            ports: &ports,
            hist: &mut hist,
            log: &mut log,
            companion: companion.as_mut().map(|c| &mut c.0),
        };
        lp.run(&mut cycle, &mut metrics, &mut trace, &mut st, probe)?
    };
    let summary_records_dropped = companion.as_ref().map_or(0, |c| c.0.dropped());
    if let Some((link, thread)) = companion {
        drop(link);
        thread.join();
    }
    if let ControllerEnd::PlantSilent(secs) = end {
        log.error(&format!("plant silent for {secs} s: sensor samples stopped without a SHUTDOWN sample"));
    }
    if let ControllerEnd::Signal(_) | ControllerEnd::CycleLimit | ControllerEnd::PlantSilent(_) = end {
        // Tell the plant: a command flagged SHUTDOWN with zero torque.
        let cmd = MotorCommand {
            seq: cycle.commands_issued(),
            stamp_ns: monotonic_ns(),
            flags: command_flags::SHUTDOWN,
            ..Default::default()
        };
        ports.send(&ports.command_pub, cmd);
        if ports.notifier.notify().is_err() {
            ports.fail();
        }
    }
    if ports.failures() > 0 {
        log.warn(&format!("{} loans/sends/notifications were refused by iceoryx2 during the run", ports.failures()));
    }
    if summary_records_dropped > 0 {
        log.warn(&format!("companion thread fell behind: {summary_records_dropped} cycle records dropped"));
    }
    log.info(&format!(
        "run ended ({end:?}): {} cycles, {} commands, {} missed periods, {} overruns, {} rejected samples",
        st.cycles,
        ports.commands_published.get(),
        st.missed,
        st.overruns,
        cycle.rejected_samples()
    ));
    let report = ControllerReport {
        mode: if opts.lockstep { "lockstep" } else { "real-time" },
        end,
        control_mode: cycle.controller().mode().to_string(),
        cycles: st.cycles,
        commands: ports.commands_published.get(),
        missed_periods: st.missed,
        overruns: st.overruns,
        cycles_without_new_sample: st.no_new_sample,
        late_samples: st.late_samples,
        stale_cycles: st.stale_cycles,
        sensor_seq_gaps: st.gaps.gaps(),
        rejected_samples: cycle.rejected_samples() + st.rejected,
        publish_failures: ports.failures(),
        summary_records_dropped,
        wake_latency: Percentiles::of(&hist.wake_latency),
        period: Percentiles::of(&hist.period),
        exec: Percentiles::of(&hist.exec),
        sensor_age: Percentiles::of(&hist.sensor_age),
        metrics: metrics.finish(),
        rt: if opts.lockstep { "lockstep (no real-time settings)".to_owned() } else { rt.report().to_string() },
        fifo: rt.report().fifo,
        pinned: rt.report().pinned,
        memory_locked: rt.report().locked,
        cpu_latency: rt.report().cpu_latency,
        rt_refusals: rt.report().refusals.clone(),
        tid,
    };
    Ok(ControllerRun { report, histograms: hist, trace })
}

#[derive(Debug, Default)]
struct LoopState {
    cycles: u64,
    missed: u64,
    overruns: u64,
    no_new_sample: u64,
    stale_cycles: u64,
    late_samples: u64,
    gaps: SeqGaps,
    last_seq: Option<u64>,
    rejected: u64,
}

impl LoopState {
    /// Note one received sensor sample.
    #[inline]
    fn saw(&mut self, publisher: u128, seq: u64) {
        self.gaps.saw(publisher, seq);
        self.last_seq = Some(seq);
    }

    /// Drain the subscriber; return the newest sample. Counts sequence gaps.
    #[inline]
    fn newest(&mut self, sub: &Subscriber<ipc::Service, JointSensorSample, ()>) -> Option<JointSensorSample> {
        let mut newest = None;
        while let Ok(Some(s)) = sub.receive() {
            self.saw(s.header().publisher_id().value(), s.seq);
            // A SHUTDOWN sample ends the run whatever its values (the last sample of a non-finite
            // safety stop is sensed from the NaN state); the caller never runs a cycle on it.
            if s.is_plausible() || s.status & sensor_status::SHUTDOWN != 0 {
                newest = Some(*s);
            } else {
                self.rejected += 1; // never used; the newest plausible sample is
            }
        }
        newest
    }
}

/// The reply to a parameter change in a lockstep run.
const LOCKSTEP_NO_TUNING: &str =
    "parameter change refused: live tuning needs a real-time run (a lockstep run is a reproducible simulation)";

/// Poll step while waiting for a late sensor sample [ns].
const SENSOR_POLL_NS: u64 = 20_000;

/// The real-time loop and what it writes into (the per-cycle state lives in [`LoopState`]).
struct RealtimeLoop<'a> {
    cfg: &'a Config,
    opts: &'a ControllerOptions,
    ports: &'a Ports,
    hist: &'a mut LoopHistograms,
    /// Publishes the `/log` lines the companion prepared.
    log: &'a mut EventLog,
    /// The companion thread's rings (None: it could not be started).
    companion: Option<&'a mut CompanionLink>,
}

impl RealtimeLoop<'_> {
    fn run(
        &mut self,
        cycle: &mut ControlCycle,
        metrics: &mut TrackingAccumulator,
        trace: &mut Vec<ControllerState>,
        st: &mut LoopState,
        probe: &mut impl CycleProbe,
    ) -> Result<ControllerEnd, ControllerError> {
        let (cfg, opts, ports) = (self.cfg, self.opts, self.ports);
        let period_ns = (cfg.timing.period_s * 1e9).round() as u64;
        let phase_ns = (cfg.timing.controller_phase_offset_s * 1e9).round() as u64;
        let wait_ns = (cfg.timing.sensor_wait_s * 1e9).round() as u64;
        // The first sample fixes the grid.
        let deadline = monotonic_ns() + (opts.connect_timeout_s * 1e9) as u64;
        let first = loop {
            if let Some(sig) = termination_requested() {
                return Ok(ControllerEnd::Signal(sig));
            }
            if let Some(s) = st.newest(&ports.sensor_sub) {
                break s;
            }
            if monotonic_ns() > deadline {
                return Err(ControllerError::NoPlant(opts.connect_timeout_s));
            }
            std::thread::sleep(Duration::from_micros(200));
        };
        if first.status & sensor_status::SHUTDOWN != 0 {
            return Ok(ControllerEnd::PlantShutdown);
        }
        ports.connect_peers();
        let mut next = first.stamp_ns + phase_ns;
        let now = monotonic_ns();
        while next <= now {
            next += period_ns;
        }
        let silence_limit = (opts.connect_timeout_s.min(1.0) / cfg.timing.period_s).ceil() as u64;
        let stale_after = (cfg.controller.sensor_timeout_s / cfg.timing.period_s).round() as u64;
        let mut silent_cycles = 0u64;
        let mut prev_wake = 0u64;
        loop {
            sleep_until_ns(next);
            let wake = monotonic_ns();
            probe.begin();
            let mut loans = 0;
            let wake_latency = wake.saturating_sub(next);
            self.hist.wake_latency.saturating_record(wake_latency);
            if prev_wake != 0 {
                self.hist.period.saturating_record(wake - prev_wake);
            }
            prev_wake = wake;
            if let Some(sig) = termination_requested() {
                probe.end(loans);
                return Ok(ControllerEnd::Signal(sig));
            }
            let mut newest = st.newest(&ports.sensor_sub);
            // Time spent waiting for a late plant sample: not the cycle's own work, so it is kept
            // out of the execution time (the late sample is counted in `late_samples`).
            let mut waited = 0u64;
            if newest.is_none() && wait_ns > 0 {
                let wait_start = monotonic_ns();
                // The plant is late: poll for its sample in a bounded window (short absolute
                // sleeps, so the FIFO thread never spins), then give up on this cycle.
                let give_up = wake + wait_ns;
                while newest.is_none() && monotonic_ns() < give_up {
                    sleep_until_ns(monotonic_ns() + SENSOR_POLL_NS);
                    newest = st.newest(&ports.sensor_sub);
                }
                if newest.is_some() {
                    st.late_samples += 1;
                }
                waited = monotonic_ns() - wait_start;
            }
            let mut record =
                CycleRecord { wake_latency_ns: wake_latency, exec_ns: None, e_nm: None, cycles: 0, missed_periods: 0 };
            match newest {
                Some(s) if s.status & sensor_status::SHUTDOWN != 0 => {
                    probe.end(loans);
                    return Ok(ControllerEnd::PlantShutdown);
                }
                Some(s) => {
                    silent_cycles = 0;
                    let (cmd, mut state) = cycle.run(&s, monotonic_ns());
                    let published = monotonic_ns();
                    // Execution: wake -> command published, minus any wait for a late sample. An
                    // overrun is judged on the whole, wait included.
                    let exec = (published - wake).saturating_sub(waited);
                    state.wake_latency_ns = wake_latency;
                    state.exec_ns = exec;
                    loans += ports.publish(&cmd, &state);
                    self.hist.exec.saturating_record(exec);
                    self.hist.sensor_age.saturating_record(published.saturating_sub(s.stamp_ns));
                    if published - wake > period_ns {
                        st.overruns += 1;
                    }
                    metrics.push(s.sim_time_s, state.e_nm, state.tau_m_nm);
                    (record.exec_ns, record.e_nm) = (Some(exec), Some(state.e_nm));
                    if trace.len() < trace.capacity() {
                        trace.push(state);
                    }
                }
                None => {
                    st.no_new_sample += 1;
                    silent_cycles += 1;
                    if silent_cycles > silence_limit {
                        probe.end(loans);
                        return Ok(ControllerEnd::PlantSilent(silence_limit as f64 * cfg.timing.period_s));
                    }
                    if silent_cycles >= stale_after {
                        // Stale sensor: command zero torque, flagged, every cycle; restart
                        // bumplessly when samples come back.
                        let (cmd, state) = cycle.stale_command(st.last_seq.unwrap_or(0), monotonic_ns());
                        loans += ports.publish(&cmd, &state);
                        if trace.len() < trace.capacity() {
                            trace.push(state);
                        }
                        cycle.restart();
                        st.stale_cycles += 1;
                    }
                }
            }
            st.cycles += 1;
            if let Some(link) = self.companion.as_deref_mut() {
                (record.cycles, record.missed_periods) = (st.cycles, st.missed);
                link.push(ToCompanion::Cycle(record));
                // Parameter requests go to the companion to be checked (that allocates).
                while let Ok(Some(r)) = ports.param_requests.receive() {
                    link.push(ToCompanion::Request(*r));
                }
                // What the companion finished: publish it, or swap the retuned controller in
                // before the next cycle (the boundary where a change takes effect).
                while let Some(m) = link.ready() {
                    loans += match m {
                        ToLoop::Summary(mut summary) => {
                            summary.stamp_ns = monotonic_ns();
                            ports.send(&ports.timing_pub, summary)
                        }
                        ToLoop::Retune { request_id, controller } => {
                            cycle.retune(controller);
                            // Named by the command it first shapes: the seq of the next command.
                            link.push(ToCompanion::Applied { request_id, cycle: cycle.commands_issued() });
                            0
                        }
                        ToLoop::Reply(r) => ports.send(&ports.param_replies, r),
                        ToLoop::State(mut s) => {
                            s.stamp_ns = monotonic_ns();
                            ports.send(&ports.param_state, s)
                        }
                        ToLoop::Log(e) => self.log.publish_prepared(e),
                    };
                }
            }
            probe.end(loans);
            if opts.max_cycles.is_some_and(|m| st.cycles >= m) {
                return Ok(ControllerEnd::CycleLimit);
            }
            // Next absolute deadline; skip (and count) the periods already missed.
            next += period_ns;
            let end = monotonic_ns();
            while next <= end {
                next += period_ns;
                st.missed += 1;
            }
        }
    }
}

fn lockstep_loop(
    opts: &ControllerOptions,
    ports: &Ports,
    cycle: &mut ControlCycle,
    metrics: &mut TrackingAccumulator,
    trace: &mut Vec<ControllerState>,
    st: &mut LoopState,
    probe: &mut impl CycleProbe,
) -> Result<ControllerEnd, ControllerError> {
    let mut last_sample = monotonic_ns();
    let mut connected = false;
    loop {
        if let Some(sig) = termination_requested() {
            return Ok(ControllerEnd::Signal(sig));
        }
        let mut got_any = false;
        while let Ok(Some(sample)) = ports.sensor_sub.receive() {
            got_any = true;
            let s = *sample;
            st.saw(sample.header().publisher_id().value(), s.seq);
            drop(sample);
            if s.status & sensor_status::SHUTDOWN != 0 {
                return Ok(ControllerEnd::PlantShutdown);
            }
            if !connected {
                ports.connect_peers();
                connected = true;
            }
            probe.begin();
            let (cmd, state) = cycle.run(&s, monotonic_ns());
            let loans = ports.publish(&cmd, &state);
            metrics.push(s.sim_time_s, state.e_nm, state.tau_m_nm);
            if trace.len() < trace.capacity() {
                trace.push(state);
            }
            st.cycles += 1;
            probe.end(loans);
            if opts.max_cycles.is_some_and(|m| st.cycles >= m) {
                return Ok(ControllerEnd::CycleLimit);
            }
        }
        // Live tuning needs the companion of a real-time run; a lockstep run refuses, saying so.
        while let Ok(Some(r)) = ports.param_requests.receive() {
            let reply = ParameterReply::new(r.request_id, param_status::STATUS_REJECTED, 0, LOCKSTEP_NO_TUNING);
            ports.send(&ports.param_replies, reply);
        }
        let now = monotonic_ns();
        if got_any {
            last_sample = now;
        } else if (now - last_sample) as f64 > opts.connect_timeout_s * 1e9 {
            return if st.cycles == 0 {
                Err(ControllerError::NoPlant(opts.connect_timeout_s))
            } else {
                Ok(ControllerEnd::PlantSilent(opts.connect_timeout_s))
            };
        }
        let _ = ports.listener.timed_wait(|_| {}, Duration::from_millis(50));
    }
}

/// The report as text: the timing table (real-time mode) and the key counters.
pub fn format_report(run: &ControllerRun) -> String {
    let r = &run.report;
    let mut s = String::new();
    if r.mode == "real-time" {
        s += &run.histograms.table();
    }
    s += &format!(
        "controller: {} / {}, {} cycles, {} commands, missed periods {}, overruns {}, late samples {}, cycles without a new sample {}, sensor seq gaps {}, rejected samples {}, publish failures {}\n",
        r.mode,
        r.control_mode,
        r.cycles,
        r.commands,
        r.missed_periods,
        r.overruns,
        r.late_samples,
        r.cycles_without_new_sample,
        r.sensor_seq_gaps,
        r.rejected_samples,
        r.publish_failures
    );
    s += &format!("controller: real-time settings: {}\n", r.rt);
    s
}
