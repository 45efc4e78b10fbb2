//! The `flexjoint controller` process: the 1 kHz torque loop, for any number of joints (the
//! paper's PD + DOB on its joint, or on every joint of an arm under gravity compensation:
//! `flexjoint_controller::ControlCycle`).
//!
//! # Real-time mode (default)
//! Set-up, in this order: `mlockall` and the CPU latency (PM QoS) request, held for the whole run
//! → the control law (an arm's model from its URDF) → iceoryx2 node and every port (their shared
//! memory is then locked) → histograms, trace buffer and metric accumulators (all allocation
//! happens here) → the companion thread (on the logger's CPU, normal priority: the live timing
//! summary and parameter changes; see [`crate::controller::companion`]) → pin the loop thread to
//! its CPU → SCHED_FIFO → prefault the stack ([`RtSession`]). A refused setting is printed on
//! stderr at once and kept in the report. Then the loop ([`loops`]), on the plant's grid: the
//! first sensor sample fixes t0; the controller wakes at t_k + phase offset with
//! `clock_nanosleep(TIMER_ABSTIME)`, takes the newest sensor sample, runs
//! [`ControlCycle::run`], publishes the command in place (loan API) and notifies the plant,
//! publishes its state, prepares the next sample's work (an arm's predicted gravity), records
//! timing, and sleeps to the next absolute deadline. A cycle that overruns skips the missed
//! periods and counts them (no catch-up burst). Nothing in the cycle locks, logs, prints, does
//! file I/O or computes percentiles; a failed loan, send or notify is counted
//! (`publish_failures`) and reported at the end.
//!
//! Allocation: the cycle's own code allocates nothing; iceoryx2 0.10's `loan_uninit` allocates
//! one small `Rc` per loaned sample (two per cycle: command and state, plus one per second for the
//! timing summary the companion computed, and one per live parameter change it hands over).
//! `tests/cycle_allocations.rs` counts both and checks that they are equal, for N = 1 and N = 7.
//!
//! # Lockstep mode (`--lockstep`)
//! Wait for the next sensor sample by polling (`flexjoint_rt::wakeup::lockstep_wait`: no event,
//! no listener), answer every sample in order, never look at the clock.

pub mod companion;
pub(crate) mod loops;

use companion::{CompanionLink, ToCompanion, ToLoop};
use flexjoint_common::clock::monotonic_ns;
use flexjoint_common::config::Config;
use flexjoint_common::metrics::TrackingAccumulator;
pub use flexjoint_common::report::{ControllerEnd, ControllerReport};
use flexjoint_common::report::{ControllerTiming, RtSettings, RunMode, TimingEvent};
use flexjoint_common::samples::{
    ControllerState, JointSensorSample, MotorCommand, ParameterReply, ParameterRequest, ParameterState, TimingSummary,
    command_flags, param_status,
};
use flexjoint_common::signals::termination_requested;
use flexjoint_common::timing::{Percentiles, new_histogram, percentile_table};
use flexjoint_ipc::events::EventLog;
use flexjoint_ipc::services::{self, Instance, IpcError, port_qos};
use flexjoint_rt::runner::MonotonicClock;
use flexjoint_rt::session::RtSession;
use flexjoint_rt::wakeup::lockstep_wait;
use flexjoint_sim::SetupError;
use hdrhistogram::Histogram;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
pub use loops::{ControllerIo, LoopState};
use loops::{CycleWork, LoopRules, RealtimeLoop};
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
    Ipc(#[from] IpcError),
    /// The config's controller cannot be built (a check against its URDF failed; names the key).
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// No sensor sample arrived in time.
    #[error("no sensor sample within {0} s (is `flexjoint plant-sim` running with the same instance?)")]
    NoPlant(f64),
    /// Another process already commands this instance's actuators.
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

    /// Loan, write, send one sample; returns the loans taken (0 or 1).
    #[inline]
    fn send<T: Copy + std::fmt::Debug + ZeroCopySend>(&self, port: &Publisher<ipc::Service, T, ()>, value: T) -> u64 {
        send_counted(port, value, &self.failures)
    }

    /// Whether the sensor publisher `id` is still connected.
    fn sensor_publisher_connected(&self, id: u128) -> bool {
        services::has_publisher(&self._services._data.0, id)
    }

    /// Who publishes sensor samples now (`plant-sim (pid N)`, ...), for the message that names a
    /// second source.
    pub fn sensor_publishers(&self) -> String {
        services::publisher_owners(&self._node, &self._services._data.0).join(", ")
    }

    /// Loans, sends and notifications refused so far.
    pub fn failures(&self) -> u64 {
        self.failures.get()
    }

    #[inline]
    fn fail(&self) {
        self.failures.set(self.failures.get() + 1);
    }
}

/// Loan, write, send one sample; the loans taken (0 or 1), a refusal counted in `failures`.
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

impl ControllerIo for Ports {
    #[inline]
    fn newest_sensor(&self, st: &mut LoopState) -> Option<JointSensorSample> {
        let mut newest = None;
        while let Ok(Some(s)) = self.sensor_sub.receive() {
            st.offer(s.header().publisher_id().value(), |id| self.sensor_publisher_connected(id), &s, &mut newest);
        }
        newest
    }
    /// Publish command and state in place; returns the number of loans taken. Every refused
    /// loan, send or notification is counted ([`Ports::failures`]).
    #[inline]
    fn publish(&self, cmd: &MotorCommand, state: &ControllerState) -> u64 {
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
    #[inline]
    fn next_sensor(&self, st: &mut LoopState) -> Option<JointSensorSample> {
        loop {
            let sample = self.sensor_sub.receive().ok().flatten()?;
            let publisher = sample.header().publisher_id().value();
            if st.admit(publisher, |id| self.sensor_publisher_connected(id)) {
                st.saw(publisher, sample.seq);
                return Some(*sample);
            }
        }
    }
    fn refuse_requests(&self, why: &str) -> u64 {
        let mut loans = 0;
        while let Ok(Some(r)) = self.param_requests.receive() {
            let reply = ParameterReply::new(r.request_id, param_status::STATUS_REJECTED, 0, why);
            loans += self.send(&self.param_replies, reply);
        }
        loans
    }
    fn wait_for_sensor(&self, timeout: Duration) {
        // The plant answers within microseconds: poll for it, no event (`lockstep_wait`).
        lockstep_wait(timeout, || self.sensor_sub.has_samples().unwrap_or(false));
    }
    #[inline]
    fn forward_requests(&self, link: &mut CompanionLink) {
        // Parameter requests go to the companion to be checked (that allocates).
        while let Ok(Some(r)) = self.param_requests.receive() {
            link.push(ToCompanion::Request(*r));
        }
    }
    #[inline]
    fn publish_from_companion(&self, m: &ToLoop, now_ns: u64) -> u64 {
        match *m {
            ToLoop::Summary(mut summary) => {
                summary.stamp_ns = now_ns;
                self.send(&self.timing_pub, summary)
            }
            ToLoop::Reply(r) => self.send(&self.param_replies, r),
            ToLoop::State(mut s) => {
                s.stamp_ns = now_ns;
                self.send(&self.param_state, s)
            }
            ToLoop::Retune { .. } | ToLoop::Log(_) => 0,
        }
    }
}

/// Run the controller process until the plant ends the run (or a signal, or `max_cycles`).
/// `probe` sees every cycle (the allocation test counts with it).
pub fn run(
    cfg: &Config,
    opts: &ControllerOptions,
    probe: &mut impl CycleProbe,
) -> Result<ControllerRun, ControllerError> {
    // Before the ports: their shared memory gets locked too.
    let mut rt = if opts.lockstep {
        RtSession::none()
    } else {
        RtSession::start(cfg.realtime.lock_memory, cfg.realtime.cpu_latency_request_us())
    };
    let mut cycle = flexjoint_sim::setup::control_cycle(cfg)?;
    let n = cycle.joints();
    let instance = Instance::for_mode(&cfg.instance, opts.lockstep)?;
    let (ports, mut log) = Ports::open(&instance)?;
    let mut hist = LoopHistograms::new();
    let joints_with_metrics = if cycle.controls() { n } else { 0 };
    let mut metrics: Vec<TrackingAccumulator> =
        (0..joints_with_metrics).map(|_| TrackingAccumulator::for_run(cfg)).collect();
    let mut trace = Vec::with_capacity(if opts.trace { cfg.cycles() as usize + 16 } else { 0 });
    // SAFETY: gettid has no preconditions.
    let tid = unsafe { libc::gettid() } as i64;
    let what = format!("{n} joint{}, {}", if n == 1 { "" } else { "s" }, cycle.mode());
    let mut companion = None;
    if !opts.lockstep {
        // Spawned before the loop thread is pinned and raised: the companion keeps normal priority.
        // The arm's model for the stability rule on live changes, read once here, not per change.
        let arm = match &cfg.arm {
            Some(_) => Some(flexjoint_sim::setup::load_arm(cfg)?.0),
            None => None,
        };
        match companion::spawn(cfg, cycle.specs().clone(), arm, cfg.realtime.logger_cpu, 1_000_000_000) {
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
        log.info(&format!("loop thread tid {tid}: {what}; {}", rt.report()));
    } else {
        log.info(&format!("lockstep mode, {what}"));
    }
    let mut st = LoopState::default();
    let summary_joint = cfg.summary_joint().min(n - 1);
    let work =
        CycleWork { cycle: &mut cycle, metrics: &mut metrics, summary_joint, trace: &mut trace, st: &mut st, probe };
    let stop = || termination_requested();
    // The host's CPU counters around the loop (never inside it): the verdict's cause.
    let cpu_before = flexjoint_common::cpu_time::now();
    let end = if opts.lockstep {
        loops::run_lockstep(opts, &MonotonicClock, &stop, &ports, work)?
    } else {
        let mut lp = RealtimeLoop {
            rules: LoopRules::new(cfg, opts),
            clock: &MonotonicClock,
            stop: &stop,
            io: &ports,
            hist: &mut hist,
            companion: companion.as_mut().map(|c| (&mut c.0, &mut log)),
        };
        lp.run(work)?
    };
    let host_cpu = flexjoint_common::cpu_time::shares(&cpu_before, &flexjoint_common::cpu_time::now());
    let summary_records_dropped = companion.as_ref().map_or(0, |c| c.0.dropped());
    if let Some((link, thread)) = companion {
        drop(link);
        thread.join();
    }
    if let ControllerEnd::PlantSilent(secs) = end {
        log.error(&format!("plant silent for {secs} s: sensor samples stopped without a SHUTDOWN sample"));
    }
    if end == ControllerEnd::SecondSensorSource {
        log.error(&format!(
            "a second sensor source on this instance ({} samples refused; publishers now: {}): one plant per controller, so the run is ended and the plant told to shut down",
            st.source.foreign,
            ports.sensor_publishers()
        ));
    }
    if let ControllerEnd::Signal(_)
    | ControllerEnd::CycleLimit
    | ControllerEnd::PlantSilent(_)
    | ControllerEnd::SecondSensorSource = end
    {
        // Tell the plant: a command flagged SHUTDOWN with zero torque.
        let cmd = MotorCommand {
            seq: cycle.commands_issued(),
            stamp_ns: monotonic_ns(),
            joint_count: n as u64,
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
        cycle.rejected_samples() + st.rejected
    ));
    let joints: Vec<_> = metrics.iter().map(TrackingAccumulator::finish).collect();
    let report = ControllerReport {
        mode: RunMode::of(opts.lockstep),
        end,
        control_mode: cycle.mode().to_string(),
        timing: ControllerTiming {
            cycles: st.cycles,
            commands: ports.commands_published.get(),
            missed_periods: st.missed,
            overruns: st.overruns,
            late_samples: st.late_samples,
            cycles_without_new_sample: st.no_new_sample,
            sensor_seq_gaps: st.gaps.gaps(),
            rejected_samples: cycle.rejected_samples() + st.rejected,
            sensor_samples_from_second_publisher: st.source.foreign,
            publish_failures: ports.failures(),
            wake_latency: Percentiles::of(&hist.wake_latency),
            period: Percentiles::of(&hist.period),
            exec: Percentiles::of(&hist.exec),
            sensor_age: Percentiles::of(&hist.sensor_age),
        },
        stale_cycles: st.stale_cycles,
        summary_records_dropped,
        metrics: joints.get(summary_joint).copied().unwrap_or_default(),
        joints,
        rt: if opts.lockstep { RtSettings::lockstep() } else { rt.report().settings() },
        tid,
        worst_wake: TimingEvent {
            size: st.worst_wake.0,
            at_s: (st.worst_wake.0 > 0).then(|| st.worst_wake.1.saturating_sub(st.first_stamp_ns) as f64 / 1e9),
        },
        longest_stall: TimingEvent {
            size: st.longest_stall.periods,
            at_s: (st.longest_stall.periods > 0)
                .then(|| st.longest_stall.from_ns.saturating_sub(st.first_stamp_ns) as f64 / 1e9),
        },
        saturated_commands: cycle.saturated_commands(),
        retunes: cycle.retunes(),
        host_cpu,
    };
    Ok(ControllerRun { report, histograms: hist, trace })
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

/// A controller that knows nothing of the run refuses every parameter request with a reason
/// (`bench ipc`'s responder, which runs the controller's cycle on its own ports).
pub fn refuse_parameter_requests(ports: &Ports, why: &str) -> u64 {
    ports.refuse_requests(why)
}
