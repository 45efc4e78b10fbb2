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
pub(crate) mod stack_loop;

use companion::{CompanionLink, ToCompanion, ToLoop};
use flexjoint_common::clock::monotonic_ns;
use flexjoint_common::config::Config;
use flexjoint_common::metrics::TrackingAccumulator;
pub use flexjoint_common::report::{ControllerEnd, ControllerReport};
use flexjoint_common::report::{ControllerTiming, RtSettings, RunMode};
use flexjoint_common::samples::{
    ControllerState, JointSensorSample, MotorCommand, ParameterReply, ParameterRequest, ParameterState, SampleCheck,
    SeqGaps, TimingSummary, command_flags, param_status, sensor_status,
};
use flexjoint_common::timing::{Percentiles, new_histogram, percentile_table};
use flexjoint_controller::cycle::ControlCycle;
use flexjoint_ipc::events::EventLog;
use flexjoint_ipc::services::{self, Instance, PortError, ServiceError, port_qos};
use flexjoint_rt::runner::{Clock, MonotonicClock};
use flexjoint_rt::session::RtSession;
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
    pub(crate) fn new() -> Self {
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
    #[error(transparent)]
    Port(#[from] PortError),
    /// No sensor sample arrived in time.
    #[error("no sensor sample within {0} s (is `flexjoint plant-sim` running with the same instance?)")]
    NoPlant(f64),
    /// The arm of an `[arm]` config could not be set up (the roles check it first, naming the key).
    #[error("{0}")]
    ArmSetup(String),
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
            sensor_sub: services::subscriber(&sensor, "sensor subscriber", Some(port_qos::LOOP_INPUT))?,
            command_pub: services::publisher(&command, "command publisher")?,
            state_pub: services::publisher(&state, "state publisher")?,
            timing_pub: services::publisher(&timing, "timing publisher")?,
            notifier: services::notifier(&command_ev, "command notifier")?,
            listener: services::listener(&sensor_ev, "sensor listener")?,
            param_requests: services::subscriber(&requests, "parameter request subscriber", None)?,
            param_replies: services::publisher(&replies, "parameter reply publisher")?,
            param_state: services::publisher(&params, "parameter state publisher")?,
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
        send_counted(port, value, &self.failures)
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

/// Loan, write and send one sample in place; the loans taken (0 or 1). A refused loan or send is
/// counted in `failures` (a `Cell`: the loop is single-threaded, no lock). Both stacks'
/// controllers publish through this.
#[inline]
pub(crate) fn send_counted<T: Copy + std::fmt::Debug + ZeroCopySend>(
    port: &Publisher<ipc::Service, T, ()>,
    value: T,
    failures: &Cell<u64>,
) -> u64 {
    match port.loan_uninit() {
        Ok(s) => {
            if s.write_payload(value).send().is_err() {
                failures.set(failures.get() + 1);
            }
            1
        }
        Err(_) => {
            failures.set(failures.get() + 1);
            0
        }
    }
}

/// Refuse every pending parameter request with `why` (a lockstep run; an arm's); the loans taken.
pub(crate) fn refuse_parameter_requests(
    requests: &Subscriber<ipc::Service, ParameterRequest, ()>,
    replies: &Publisher<ipc::Service, ParameterReply, ()>,
    why: &str,
    failures: &Cell<u64>,
) -> u64 {
    let mut loans = 0;
    while let Ok(Some(r)) = requests.receive() {
        loans +=
            send_counted(replies, ParameterReply::new(r.request_id, param_status::STATUS_REJECTED, 0, why), failures);
    }
    loans
}

/// Run the controller process until the plant ends the run (or a signal, or `max_cycles`).
pub fn run(
    cfg: &Config,
    opts: &ControllerOptions,
    probe: &mut impl CycleProbe,
) -> Result<ControllerRun, ControllerError> {
    if cfg.arm.is_some() {
        return crate::arm::controller::run(cfg, opts, probe);
    }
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
        lockstep_loop(
            opts,
            &ports,
            CycleWork { cycle: &mut cycle, metrics: &mut metrics, trace: &mut trace, st: &mut st, probe },
        )?
    } else {
        let mut lp = RealtimeLoop {
            rules: LoopRules::new(cfg, opts),
            clock: &MonotonicClock,
            io: &ports,
            hist: &mut hist,
            companion: companion.as_mut().map(|c| (&mut c.0, &mut log)),
        };
        lp.run(CycleWork { cycle: &mut cycle, metrics: &mut metrics, trace: &mut trace, st: &mut st, probe })?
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
        mode: RunMode::of(opts.lockstep),
        end,
        control_mode: cycle.controller().mode().to_string(),
        timing: ControllerTiming {
            cycles: st.cycles,
            commands: ports.commands_published.get(),
            missed_periods: st.missed,
            overruns: st.overruns,
            late_samples: st.late_samples,
            cycles_without_new_sample: st.no_new_sample,
            sensor_seq_gaps: st.gaps.gaps(),
            rejected_samples: cycle.rejected_samples() + st.rejected,
            publish_failures: ports.failures(),
            wake_latency: Percentiles::of(&hist.wake_latency),
            period: Percentiles::of(&hist.period),
            exec: Percentiles::of(&hist.exec),
            sensor_age: Percentiles::of(&hist.sensor_age),
        },
        stale_cycles: st.stale_cycles,
        summary_records_dropped,
        metrics: metrics.finish(),
        joints: Vec::new(),
        rt: if opts.lockstep { RtSettings::lockstep() } else { rt.report().settings() },
        tid,
    };
    Ok(ControllerRun { report, histograms: hist, trace })
}

/// The loop's counters, and what it remembers of the sensor stream.
#[derive(Debug, Default)]
pub struct LoopState {
    pub(crate) cycles: u64,
    pub(crate) missed: u64,
    pub(crate) overruns: u64,
    pub(crate) no_new_sample: u64,
    pub(crate) stale_cycles: u64,
    pub(crate) late_samples: u64,
    pub(crate) gaps: SeqGaps,
    pub(crate) last_seq: Option<u64>,
    pub(crate) rejected: u64,
}

impl LoopState {
    /// Note one received sensor sample.
    #[inline]
    pub(crate) fn saw(&mut self, publisher: u128, seq: u64) {
        self.gaps.saw(publisher, seq);
        self.last_seq = Some(seq);
    }

    /// One received sample of `publisher`: counted, checked, and kept in `newest` if usable.
    #[inline]
    pub fn offer(&mut self, publisher: u128, s: &JointSensorSample, newest: &mut Option<JointSensorSample>) {
        self.saw(publisher, s.seq);
        // A SHUTDOWN sample ends the run whatever its values (the last sample of a non-finite
        // safety stop is sensed from the NaN state); the caller never runs a cycle on it.
        if s.is_plausible() || s.status_bits().has(sensor_status::SHUTDOWN) {
            *newest = Some(*s);
        } else {
            self.rejected += 1; // never used; the newest plausible sample is
        }
    }
}

/// What a loop (real-time or lockstep) works on, borrowed from the run: the control cycle, the
/// metrics and trace it feeds, its counters, the probe around each cycle.
struct CycleWork<'a, Pr: CycleProbe> {
    cycle: &'a mut ControlCycle,
    metrics: &'a mut TrackingAccumulator,
    trace: &'a mut Vec<ControllerState>,
    st: &'a mut LoopState,
    probe: &'a mut Pr,
}

/// The reply to a parameter change in a lockstep run.
pub(crate) const LOCKSTEP_NO_TUNING: &str =
    "parameter change refused: live tuning needs a real-time run (a lockstep run is a reproducible simulation)";

/// Poll step while waiting for a late sensor sample [ns].
pub(crate) const SENSOR_POLL_NS: u64 = 20_000;

/// What the real-time loop needs from the world besides the clock: the sensor samples in, the
/// command and state out, and (with a companion thread) the parameter and timing traffic.
/// [`Ports`] in production; a scripted fake in the unit tests of the timing rules.
pub trait ControllerIo {
    /// Take every sensor sample received since the last call into `st` (sequence gaps,
    /// plausibility); the newest usable one.
    fn newest_sensor(&self, st: &mut LoopState) -> Option<JointSensorSample>;
    /// Publish command and state (and notify the plant); the loans taken.
    fn publish(&self, cmd: &MotorCommand, state: &ControllerState) -> u64;
    /// Connect to the peers' ports before the first cycle (see [`Ports::connect_peers`]).
    fn connect_peers(&self) {}
    /// The next received sensor sample in order, counted into `st` (lockstep).
    fn next_sensor(&self, _st: &mut LoopState) -> Option<JointSensorSample> {
        None
    }
    /// Refuse every pending parameter request with `why`; the loans taken.
    fn refuse_requests(&self, _why: &str) -> u64 {
        0
    }
    /// Sleep until the sensor event or `timeout` (lockstep).
    fn wait_for_sensor(&self, _timeout: Duration) {}
    /// Hand the companion thread this cycle's parameter requests and publish or apply what it
    /// finished; the loans taken.
    fn exchange_with_companion(
        &self,
        _link: &mut CompanionLink,
        _cycle: &mut ControlCycle,
        _log: &mut EventLog,
        _now_ns: u64,
    ) -> u64 {
        0
    }
}

impl ControllerIo for Ports {
    #[inline]
    fn newest_sensor(&self, st: &mut LoopState) -> Option<JointSensorSample> {
        let mut newest = None;
        while let Ok(Some(s)) = self.sensor_sub.receive() {
            st.offer(s.header().publisher_id().value(), &s, &mut newest);
        }
        newest
    }
    #[inline]
    fn publish(&self, cmd: &MotorCommand, state: &ControllerState) -> u64 {
        Ports::publish(self, cmd, state)
    }
    fn connect_peers(&self) {
        Ports::connect_peers(self);
    }
    #[inline]
    fn next_sensor(&self, st: &mut LoopState) -> Option<JointSensorSample> {
        let sample = self.sensor_sub.receive().ok().flatten()?;
        st.saw(sample.header().publisher_id().value(), sample.seq);
        Some(*sample)
    }
    fn refuse_requests(&self, why: &str) -> u64 {
        refuse_parameter_requests(&self.param_requests, &self.param_replies, why, &self.failures)
    }
    fn wait_for_sensor(&self, timeout: Duration) {
        let _ = self.listener.timed_wait(|_| {}, timeout);
    }
    #[inline]
    fn exchange_with_companion(
        &self,
        link: &mut CompanionLink,
        cycle: &mut ControlCycle,
        log: &mut EventLog,
        now_ns: u64,
    ) -> u64 {
        let mut loans = 0;
        // Parameter requests go to the companion to be checked (that allocates).
        while let Ok(Some(r)) = self.param_requests.receive() {
            link.push(ToCompanion::Request(*r));
        }
        // What the companion finished: publish it, or swap the retuned controller in before the
        // next cycle (the boundary where a change takes effect).
        while let Some(m) = link.ready() {
            loans += match m {
                ToLoop::Summary(mut summary) => {
                    summary.stamp_ns = now_ns;
                    self.send(&self.timing_pub, summary)
                }
                ToLoop::Retune { request_id, controller } => {
                    cycle.retune(controller);
                    // Named by the command it first shapes: the seq of the next command.
                    link.push(ToCompanion::Applied { request_id, cycle: cycle.commands_issued() });
                    0
                }
                ToLoop::Reply(r) => self.send(&self.param_replies, r),
                ToLoop::State(mut s) => {
                    s.stamp_ns = now_ns;
                    self.send(&self.param_state, s)
                }
                ToLoop::Log(e) => log.publish_prepared(e),
            };
        }
        loans
    }
}

/// The real-time loop's rules in the period's units, from the config and options.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LoopRules {
    pub(crate) period_ns: u64,
    pub(crate) phase_ns: u64,
    /// How long a wake-up waits for a late plant sample.
    pub(crate) wait_ns: u64,
    /// How long to wait for the plant's first sample.
    pub(crate) connect_timeout_ns: u64,
    /// Cycles without a new sample after which the plant is taken as gone.
    pub(crate) silence_limit: u64,
    /// Cycles without a new sample after which the sensor is stale (zero torque).
    pub(crate) stale_after: u64,
    pub(crate) max_cycles: Option<u64>,
}

impl LoopRules {
    pub(crate) fn new(cfg: &Config, opts: &ControllerOptions) -> Self {
        let ns = |s: f64| (s * 1e9).round() as u64;
        Self {
            period_ns: ns(cfg.timing.period_s),
            phase_ns: ns(cfg.timing.controller_phase_offset_s),
            wait_ns: ns(cfg.timing.sensor_wait_s),
            connect_timeout_ns: ns(opts.connect_timeout_s),
            silence_limit: (opts.connect_timeout_s.min(1.0) / cfg.timing.period_s).ceil() as u64,
            stale_after: (cfg.controller.sensor_timeout_s / cfg.timing.period_s).round() as u64,
            max_cycles: opts.max_cycles,
        }
    }
}

/// The real-time loop: the control cycle on the shared runner's [`Grid`], time from a [`Clock`],
/// samples through a [`ControllerIo`]. What it writes into (the counters) is [`LoopState`].
struct RealtimeLoop<'a, C: Clock, P: ControllerIo> {
    rules: LoopRules,
    clock: &'a C,
    io: &'a P,
    hist: &'a mut LoopHistograms,
    /// The companion thread's rings and the log its `/log` lines go to (None: no companion).
    companion: Option<(&'a mut CompanionLink, &'a mut EventLog)>,
}

impl<C: Clock, P: ControllerIo> RealtimeLoop<'_, C, P> {
    fn run(&mut self, work: CycleWork<'_, impl CycleProbe>) -> Result<ControllerEnd, ControllerError> {
        let CycleWork { cycle, metrics, trace, st, probe } = work;
        let mut body = JointCycle { io: self.io, cycle, metrics, trace };
        let companion = self.companion.as_mut().map(|(l, g)| (&mut **l, &mut **g));
        stack_loop::run_realtime(self.rules, self.clock, &mut body, st, self.hist, companion, probe)
    }
}

/// The one-joint stack for the loops of [`stack_loop`]: the paper's cycle ([`ControlCycle`]) on
/// [`JointSensorSample`]s, its metrics and trace, through a [`ControllerIo`].
struct JointCycle<'a, P: ControllerIo> {
    io: &'a P,
    cycle: &'a mut ControlCycle,
    metrics: &'a mut TrackingAccumulator,
    trace: &'a mut Vec<ControllerState>,
}

impl<P: ControllerIo> stack_loop::StackCycle for JointCycle<'_, P> {
    type Sample = JointSensorSample;
    type Output = (MotorCommand, ControllerState);

    #[inline]
    fn newest_sensor(&mut self, st: &mut LoopState) -> Option<JointSensorSample> {
        self.io.newest_sensor(st)
    }
    #[inline]
    fn next_sensor(&mut self, st: &mut LoopState) -> Option<JointSensorSample> {
        self.io.next_sensor(st)
    }
    #[inline]
    fn stamp_ns(s: &JointSensorSample) -> u64 {
        s.stamp_ns
    }
    #[inline]
    fn is_shutdown(s: &JointSensorSample) -> bool {
        s.status_bits().has(sensor_status::SHUTDOWN)
    }
    fn connect_peers(&mut self) {
        self.io.connect_peers();
    }
    #[inline]
    fn compute(&mut self, s: &JointSensorSample, now_ns: u64) -> Self::Output {
        self.cycle.run(s, now_ns)
    }
    #[inline]
    fn publish(
        &mut self,
        (cmd, mut state): Self::Output,
        s: &JointSensorSample,
        wake_ns: u64,
        exec_ns: u64,
    ) -> (u64, f64) {
        state.wake_latency_ns = wake_ns;
        state.exec_ns = exec_ns;
        let loans = self.io.publish(&cmd, &state);
        self.metrics.push(s.sim_time_s, state.e_nm, state.tau_m_nm);
        if self.trace.len() < self.trace.capacity() {
            self.trace.push(state);
        }
        (loans, state.e_nm)
    }
    fn stale(&mut self, last_seq: u64, now_ns: u64) -> u64 {
        let (cmd, state) = self.cycle.stale_command(last_seq, now_ns);
        let loans = self.io.publish(&cmd, &state);
        if self.trace.len() < self.trace.capacity() {
            self.trace.push(state);
        }
        self.cycle.restart();
        loans
    }
    #[inline]
    fn after_cycle(&mut self, companion: Option<(&mut CompanionLink, &mut EventLog)>, now_ns: u64) -> u64 {
        companion.map_or(0, |(link, log)| self.io.exchange_with_companion(link, self.cycle, log, now_ns))
    }
    fn refuse_requests(&mut self, why: &str) -> u64 {
        self.io.refuse_requests(why)
    }
    fn wait_for_sensor(&mut self, timeout: Duration) {
        self.io.wait_for_sensor(timeout);
    }
}

fn lockstep_loop(
    opts: &ControllerOptions,
    ports: &Ports,
    work: CycleWork<'_, impl CycleProbe>,
) -> Result<ControllerEnd, ControllerError> {
    let CycleWork { cycle, metrics, trace, st, probe } = work;
    stack_loop::run_lockstep(opts, &mut JointCycle { io: ports, cycle, metrics, trace }, st, probe)
}

/// The report as text: the timing table (real-time mode) and the key counters.
pub fn format_report(run: &ControllerRun) -> String {
    let r = &run.report;
    let t = &r.timing;
    let mut s = String::new();
    if r.mode == RunMode::RealTime {
        s += &run.histograms.table();
    }
    s += &format!(
        "controller: {} / {}, {} cycles, {} commands, missed periods {}, overruns {}, late samples {}, cycles without a new sample {}, sensor seq gaps {}, rejected samples {}, publish failures {}\n",
        r.mode,
        r.control_mode,
        t.cycles,
        t.commands,
        t.missed_periods,
        t.overruns,
        t.late_samples,
        t.cycles_without_new_sample,
        t.sensor_seq_gaps,
        t.rejected_samples,
        t.publish_failures
    );
    s += &format!("controller: real-time settings: {}\n", r.rt.rt);
    s
}

/// The timing rules of docs/FAULTS.md that the controller's real-time loop applies, on a mock
/// clock with a scripted plant: no processes, no wall time, every instant exact.
#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_rt::runner::MockClock;
    use std::cell::RefCell;
    use std::collections::VecDeque;

    const T: u64 = 1_000_000;
    /// The plant's first tick.
    const T0: u64 = 1_000_000_000;
    /// When a sample reaches the controller after its stamp (before the 125 us wake-up).
    const TRANSIT: u64 = 50_000;
    /// The cycle's own work, charged to the clock at each wake-up.
    const WORK: u64 = 10_000;

    /// A scripted plant: samples become visible at their arrival instants on the mock clock.
    struct FakePlant<'a> {
        clock: &'a MockClock,
        pending: RefCell<VecDeque<(u64, JointSensorSample)>>,
        published: RefCell<Vec<(MotorCommand, ControllerState)>>,
    }

    impl<'a> FakePlant<'a> {
        fn new(clock: &'a MockClock) -> Self {
            Self { clock, pending: Default::default(), published: Default::default() }
        }
        /// Sample k stamped T0 + kT, arriving `TRANSIT + extra` later.
        fn tick(&self, k: u64, extra_delay_ns: u64) {
            self.push(k, sample(k), extra_delay_ns);
        }
        fn push(&self, k: u64, s: JointSensorSample, extra_delay_ns: u64) {
            self.pending.borrow_mut().push_back((T0 + k * T + TRANSIT + extra_delay_ns, s));
        }
        fn ticks(&self, ks: impl IntoIterator<Item = u64>) {
            for k in ks {
                self.tick(k, 0);
            }
        }
        fn shutdown_at(&self, k: u64) {
            let mut s = sample(k);
            (s.status, s.tau_nm, s.link_angle_rad) = (sensor_status::SHUTDOWN, f64::NAN, f64::NAN);
            self.push(k, s, 0);
        }
    }

    fn sample(k: u64) -> JointSensorSample {
        JointSensorSample {
            seq: k,
            stamp_ns: T0 + k * T,
            sim_time_s: k as f64 * 1e-3,
            tau_nm: 0.5,
            ..Default::default()
        }
    }

    impl ControllerIo for FakePlant<'_> {
        fn newest_sensor(&self, st: &mut LoopState) -> Option<JointSensorSample> {
            let mut newest = None;
            let mut q = self.pending.borrow_mut();
            while q.front().is_some_and(|(at, _)| *at <= self.clock.now_ns()) {
                let (_, s) = q.pop_front().unwrap();
                st.offer(1, &s, &mut newest);
            }
            newest
        }
        fn publish(&self, cmd: &MotorCommand, state: &ControllerState) -> u64 {
            self.published.borrow_mut().push((*cmd, *state));
            0
        }
    }

    struct Outcome {
        end: Result<ControllerEnd, ControllerError>,
        st: LoopState,
        hist: LoopHistograms,
        published: Vec<(MotorCommand, ControllerState)>,
    }

    /// Charges each cycle's work to the mock clock at its start: `WORK`, plus `extra_ns` in cycle
    /// number `at` (1-based; 0 = never).
    struct Work<'a> {
        clock: &'a MockClock,
        at: u64,
        extra_ns: u64,
        cycles: u64,
    }

    impl CycleProbe for Work<'_> {
        fn begin(&mut self) {
            self.cycles += 1;
            self.clock.advance(WORK + if self.cycles == self.at { self.extra_ns } else { 0 });
        }
    }

    /// Run the real-time loop on `plant` until it ends, with `extra_ns` of work in cycle `at`.
    fn run_with(clock: &MockClock, plant: &FakePlant, opts: &ControllerOptions, at: u64, extra_ns: u64) -> Outcome {
        let cfg = Config::default();
        let mut hist = LoopHistograms::new();
        let mut cycle = ControlCycle::new(&cfg);
        let mut metrics = TrackingAccumulator::for_run(&cfg);
        let mut st = LoopState::default();
        let mut lp =
            RealtimeLoop { rules: LoopRules::new(&cfg, opts), clock, io: plant, hist: &mut hist, companion: None };
        let mut work = Work { clock, at, extra_ns, cycles: 0 };
        let end = lp.run(CycleWork {
            cycle: &mut cycle,
            metrics: &mut metrics,
            trace: &mut Vec::new(),
            st: &mut st,
            probe: &mut work,
        });
        Outcome { end, st, hist, published: plant.published.take() }
    }

    fn run_on(clock: &MockClock, plant: &FakePlant, opts: &ControllerOptions) -> Outcome {
        run_with(clock, plant, opts, 0, 0)
    }

    fn opts() -> ControllerOptions {
        ControllerOptions { connect_timeout_s: 30.0, ..Default::default() }
    }

    #[test]
    fn deadlines_sit_on_the_plants_grid_plus_the_phase_and_latency_is_measured_against_them() {
        let clock = MockClock::new(T0);
        clock.wake_late_always(40_000);
        let plant = FakePlant::new(&clock);
        plant.ticks(0..50);
        plant.shutdown_at(50);
        let out = run_on(&clock, &plant, &opts());
        assert_eq!(out.end.unwrap(), ControllerEnd::PlantShutdown);
        // Every cycle woke 40 us after t_k + 125 us and used sample k (the first one fixed the grid).
        // (the histogram keeps 3 significant digits: 40 us is recorded to within 0.1 %)
        let (lo, hi) = (out.hist.wake_latency.min(), out.hist.wake_latency.max());
        assert!(lo.abs_diff(40_000) <= 40 && hi.abs_diff(40_000) <= 40, "wake latency {lo}..{hi} ns");
        assert!(out.published.windows(2).all(|w| w[1].0.sensor_seq == w[0].0.sensor_seq + 1));
        assert_eq!((out.st.missed, out.st.overruns, out.st.late_samples, out.st.stale_cycles), (0, 0, 0, 0));
        assert!(out.published.iter().all(|(_, s)| s.exec_ns == WORK));
    }

    #[test]
    fn a_stale_sensor_commands_zero_torque_flagged_every_cycle_and_recovers_bumplessly() {
        let clock = MockClock::new(T0);
        let plant = FakePlant::new(&clock);
        // The plant stalls for 20 periods (ticks 21..=40 never come), then resumes.
        plant.ticks((0..=20).chain(41..60));
        plant.shutdown_at(60);
        let out = run_on(&clock, &plant, &opts());
        assert_eq!(out.end.unwrap(), ControllerEnd::PlantShutdown);
        // sensor_timeout_s = 5 ms: from the 5th silent cycle on, 16 of the 20.
        assert_eq!(out.st.no_new_sample, 20);
        assert_eq!(out.st.stale_cycles, 16);
        let stale: Vec<_> =
            out.published.iter().filter(|(c, _)| c.flag_bits().has(command_flags::STALE_SENSOR)).collect();
        assert_eq!(stale.len(), 16);
        assert!(stale.iter().all(|(c, s)| c.tau_m_nm == 0.0 && s.flag_bits().has(command_flags::STALE_SENSOR)));
        // Commands resume, unflagged, on the first sample back.
        let after: Vec<_> = out.published.iter().filter(|(c, _)| c.sensor_seq >= 41).collect();
        assert_eq!(after.first().map(|(c, _)| c.sensor_seq), Some(41));
        assert!(after.iter().all(|(c, _)| !c.flag_bits().has(command_flags::STALE_SENSOR)));
    }

    #[test]
    fn a_plant_gone_for_good_ends_the_run_after_one_second_of_silence() {
        let clock = MockClock::new(T0);
        let plant = FakePlant::new(&clock);
        plant.ticks(0..10);
        let out = run_on(&clock, &plant, &opts());
        assert_eq!(out.end.unwrap(), ControllerEnd::PlantSilent(1.0));
        // 1000 silent cycles are tolerated; the 1001st ends the run.
        assert_eq!(out.st.no_new_sample, 1001);
        assert_eq!(out.st.stale_cycles, 1000 - 5 + 1);
        // A shorter --connect-timeout shortens the limit.
        let clock = MockClock::new(T0);
        let plant = FakePlant::new(&clock);
        plant.ticks(0..10);
        let out = run_on(&clock, &plant, &ControllerOptions { connect_timeout_s: 0.25, ..opts() });
        assert_eq!(out.end.unwrap(), ControllerEnd::PlantSilent(0.25));
    }

    #[test]
    fn a_late_sample_is_waited_for_within_the_window_and_kept_out_of_the_execution_time() {
        let clock = MockClock::new(T0);
        let plant = FakePlant::new(&clock);
        plant.ticks(0..10);
        // Sample 10 arrives 200 us after the wake-up (inside the 300 us window).
        plant.tick(10, 125_000 - TRANSIT + 200_000);
        plant.ticks(11..20);
        // Sample 20 arrives 400 us after the wake-up: the window gives up, the next cycle takes
        // sample 21 (the newest) and 20 is never used.
        plant.tick(20, 125_000 - TRANSIT + 400_000);
        plant.ticks(21..30);
        plant.shutdown_at(30);
        let out = run_on(&clock, &plant, &opts());
        assert_eq!(out.end.unwrap(), ControllerEnd::PlantShutdown);
        assert_eq!(out.st.late_samples, 1);
        assert_eq!(out.st.no_new_sample, 1);
        let late = out.published.iter().find(|(c, _)| c.sensor_seq == 10).expect("sample 10 was used");
        assert_eq!(late.1.exec_ns, WORK, "the wait is not execution time");
        assert!(!out.published.iter().any(|(c, _)| c.sensor_seq == 20));
        assert!(out.published.iter().any(|(c, _)| c.sensor_seq == 21));
    }

    #[test]
    fn an_overrun_is_counted_and_the_periods_it_lost_are_skipped_not_caught_up() {
        let clock = MockClock::new(T0);
        let plant = FakePlant::new(&clock);
        plant.ticks(0..40);
        plant.shutdown_at(40);
        // Cycle 10 runs 2.5 periods: the two deadlines after it pass during it.
        let out = run_with(&clock, &plant, &opts(), 10, 5 * T / 2);
        assert_eq!(out.end.unwrap(), ControllerEnd::PlantShutdown);
        assert_eq!(out.st.overruns, 1);
        assert_eq!(out.st.missed, 2);
        // No burst: consecutive wake-ups are never closer than a period.
        assert!(out.hist.period.min() >= T - 1_000, "period min {}", out.hist.period.min());
        // After the overrun the loop uses the newest sample: two samples were skipped.
        let seqs: Vec<u64> = out.published.iter().map(|(c, _)| c.sensor_seq).collect();
        let jumps = seqs.windows(2).filter(|w| w[1] != w[0] + 1).count();
        assert_eq!(jumps, 1, "{seqs:?}");
    }

    #[test]
    fn a_shutdown_sample_with_non_finite_values_ends_the_run_without_a_cycle_on_it() {
        let clock = MockClock::new(T0);
        let plant = FakePlant::new(&clock);
        plant.ticks(0..5);
        plant.shutdown_at(5);
        let out = run_on(&clock, &plant, &opts());
        assert_eq!(out.end.unwrap(), ControllerEnd::PlantShutdown);
        assert_eq!(out.st.rejected, 0);
        assert!(out.published.iter().all(|(c, s)| c.sensor_seq < 5 && s.tau_nm.is_finite()));
    }

    #[test]
    fn no_first_sample_within_the_connect_timeout_is_an_error_naming_the_plant() {
        let clock = MockClock::new(T0);
        let plant = FakePlant::new(&clock);
        let out = run_on(&clock, &plant, &ControllerOptions { connect_timeout_s: 0.5, ..opts() });
        assert!(matches!(out.end, Err(ControllerError::NoPlant(s)) if s == 0.5));
        assert!(clock.now_ns() >= T0 + 500_000_000, "it waited the whole timeout");
    }
}
