//! The `flexjoint controller` process: the 1 kHz torque loop.
//!
//! # Real-time mode (default)
//! Set-up, in this order: `mlockall` → iceoryx2 node and every port (their shared memory is then
//! locked) → histograms, trace buffer and metric accumulators (all allocation happens here) → pin
//! the thread to its CPU → SCHED_FIFO → prefault the stack. A refused setting is printed on stderr
//! at once and kept in the report. Then the loop, on the plant's grid: the first sensor sample
//! fixes t0; the controller wakes at t_k + phase offset with `clock_nanosleep(TIMER_ABSTIME)`,
//! takes the newest sensor sample, runs [`ControlCycle::run`], publishes the command in place
//! (loan API) and notifies the plant, publishes its state, records timing, and sleeps to the next
//! absolute deadline. A cycle that overruns skips the missed periods and counts them (no catch-up
//! burst). Nothing in the cycle locks, logs, prints or does file I/O.
//!
//! Allocation: the cycle's own code allocates nothing; iceoryx2 0.10's `loan_uninit` allocates
//! one small `Rc` per loaned sample (two per cycle: command and state, plus one per second for the
//! timing summary). `tests/cycle_allocations.rs` counts both and checks that they are equal.
//!
//! # Lockstep mode (`--lockstep`)
//! Wait for the sensor event, answer every sample in order, never look at the clock.

use crate::cycle::ControlCycle;
use flexjoint_common::clock::{monotonic_ns, sleep_until_ns};
use flexjoint_common::config::Config;
use flexjoint_common::events::EventLog;
use flexjoint_common::metrics::{TrackingAccumulator, TrackingMetrics};
use flexjoint_common::rt::{self, RtReport};
use flexjoint_common::samples::{
    ControllerState, JointSensorSample, MotorCommand, SampleCheck, SeqGaps, TimingSummary, command_flags, sensor_status,
};
use flexjoint_common::services::{self, Instance, ServiceError};
use flexjoint_common::signals::termination_requested;
use flexjoint_common::timing::{Percentiles, new_histogram, percentile_table};
use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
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
    /// Commands published.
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

/// The controller's ports (also the responder of `bench ipc`, so it measures these very ports).
pub(crate) struct Ports {
    pub(crate) sensor_sub: Subscriber<ipc::Service, JointSensorSample, ()>,
    command_pub: Publisher<ipc::Service, MotorCommand, ()>,
    state_pub: Publisher<ipc::Service, ControllerState, ()>,
    timing_pub: Publisher<ipc::Service, TimingSummary, ()>,
    notifier: Notifier<ipc::Service>,
    pub(crate) listener: Listener<ipc::Service>,
    // The services must outlive the ports.
    _services: (
        services::PubSub<JointSensorSample>,
        services::PubSub<MotorCommand>,
        services::PubSub<ControllerState>,
        services::PubSub<TimingSummary>,
        services::EventService,
        services::EventService,
    ),
    _node: services::StackNode,
}

impl Ports {
    pub(crate) fn open(instance: &Instance) -> Result<(Self, EventLog), ControllerError> {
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
            _services: (sensor, command, state, timing, sensor_ev, command_ev),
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
        let _ = self.notifier.update_connections();
    }

    /// The sensor listener's descriptor (readable when the plant notified).
    pub(crate) fn sensor_event_fd(&self) -> libc::c_int {
        // SAFETY: the listener lives as long as `self`; its descriptor never changes.
        unsafe { self.listener.file_descriptor().native_handle() }
    }

    /// Publish command and state in place; returns the number of loans taken.
    #[inline]
    pub(crate) fn publish(&self, cmd: &MotorCommand, state: &ControllerState) -> u64 {
        let mut loans = 0;
        if let Ok(s) = self.command_pub.loan_uninit() {
            loans += 1;
            let _ = s.write_payload(*cmd).send();
        }
        let _ = self.notifier.notify();
        if let Ok(s) = self.state_pub.loan_uninit() {
            loans += 1;
            let _ = s.write_payload(*state).send();
        }
        loans
    }
}

/// Run the controller process until the plant ends the run (or a signal, or `max_cycles`).
pub fn run(
    cfg: &Config,
    opts: &ControllerOptions,
    probe: &mut impl CycleProbe,
) -> Result<ControllerRun, ControllerError> {
    let mut rt_report = RtReport::default();
    if cfg.realtime.lock_memory && !opts.lockstep {
        rt::lock_memory(&mut rt_report);
    }
    let instance = Instance::for_mode(&cfg.instance, opts.lockstep)?;
    let (ports, mut log) = Ports::open(&instance)?;
    let mut hist = LoopHistograms::new();
    let mut cycle = ControlCycle::new(cfg);
    let mut metrics = TrackingAccumulator::for_run(cfg);
    let mut trace = Vec::with_capacity(if opts.trace { cfg.cycles() as usize + 16 } else { 0 });
    // SAFETY: gettid has no preconditions.
    let tid = unsafe { libc::gettid() } as i64;
    if !opts.lockstep {
        rt::pin_current_thread(cfg.realtime.controller_cpu, &mut rt_report);
        rt::set_fifo_priority(cfg.realtime.controller_priority, &mut rt_report);
        rt::prefault_stack(256 * 1024);
        for r in &rt_report.refusals {
            log.warn(&format!("{r}; timing figures of this run are not real-time figures"));
        }
        log.info(&format!("loop thread tid {tid}: {rt_report}"));
    } else {
        log.info(&format!("lockstep mode, {}", cfg.controller.mode));
    }
    let mut st = LoopState::default();
    let end = if opts.lockstep {
        lockstep_loop(opts, &ports, &mut cycle, &mut metrics, &mut trace, &mut st, probe)?
    } else {
        realtime_loop(cfg, opts, &ports, &mut cycle, &mut metrics, &mut hist, &mut trace, &mut st, probe)?
    };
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
        if let Ok(s) = ports.command_pub.loan_uninit() {
            let _ = s.write_payload(cmd).send();
        }
        let _ = ports.notifier.notify();
    }
    log.info(&format!(
        "run ended ({end:?}): {} cycles, {} commands, {} missed periods, {} overruns, {} rejected samples",
        st.cycles,
        cycle.commands_issued(),
        st.missed,
        st.overruns,
        cycle.rejected_samples()
    ));
    let report = ControllerReport {
        mode: if opts.lockstep { "lockstep" } else { "real-time" },
        end,
        control_mode: cycle.controller().mode().to_string(),
        cycles: st.cycles,
        commands: cycle.commands_issued(),
        missed_periods: st.missed,
        overruns: st.overruns,
        cycles_without_new_sample: st.no_new_sample,
        late_samples: st.late_samples,
        stale_cycles: st.stale_cycles,
        sensor_seq_gaps: st.gaps.gaps(),
        rejected_samples: cycle.rejected_samples() + st.rejected,
        wake_latency: Percentiles::of(&hist.wake_latency),
        period: Percentiles::of(&hist.period),
        exec: Percentiles::of(&hist.exec),
        sensor_age: Percentiles::of(&hist.sensor_age),
        metrics: metrics.finish(),
        rt: if opts.lockstep { "lockstep (no real-time settings)".to_owned() } else { rt_report.to_string() },
        fifo: rt_report.fifo,
        pinned: rt_report.pinned,
        memory_locked: rt_report.locked,
        rt_refusals: rt_report.refusals.clone(),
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

/// Poll step while waiting for a late sensor sample [ns].
const SENSOR_POLL_NS: u64 = 20_000;

#[allow(clippy::too_many_arguments)]
fn realtime_loop(
    cfg: &Config,
    opts: &ControllerOptions,
    ports: &Ports,
    cycle: &mut ControlCycle,
    metrics: &mut TrackingAccumulator,
    hist: &mut LoopHistograms,
    trace: &mut Vec<ControllerState>,
    st: &mut LoopState,
    probe: &mut impl CycleProbe,
) -> Result<ControllerEnd, ControllerError> {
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
    let mut summary_seq = 0u64;
    let mut next_summary = next + 1_000_000_000;
    loop {
        sleep_until_ns(next);
        let wake = monotonic_ns();
        probe.begin();
        let mut loans = 0;
        hist.wake_latency.saturating_record(wake.saturating_sub(next));
        if prev_wake != 0 {
            hist.period.saturating_record(wake - prev_wake);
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
            // The plant is late: poll for its sample in a bounded window (short absolute sleeps,
            // so the FIFO thread never spins), then give up on this cycle.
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
                state.wake_latency_ns = wake.saturating_sub(next);
                state.exec_ns = exec;
                loans += ports.publish(&cmd, &state);
                hist.exec.saturating_record(exec);
                hist.sensor_age.saturating_record(published.saturating_sub(s.stamp_ns));
                if published - wake > period_ns {
                    st.overruns += 1;
                }
                metrics.push(s.sim_time_s, state.e_nm, state.tau_m_nm);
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
                    // Stale sensor: command zero torque, flagged, every cycle; restart bumplessly
                    // when samples come back.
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
        if wake >= next_summary {
            loans += publish_summary(ports, hist, metrics, st, &mut summary_seq, wake);
            next_summary += 1_000_000_000;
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

fn publish_summary(
    ports: &Ports,
    hist: &LoopHistograms,
    metrics: &TrackingAccumulator,
    st: &LoopState,
    seq: &mut u64,
    now: u64,
) -> u64 {
    let w = Percentiles::of(&hist.wake_latency);
    let x = Percentiles::of(&hist.exec);
    let summary = TimingSummary {
        seq: *seq,
        stamp_ns: now,
        cycles: st.cycles,
        missed_periods: st.missed,
        wake_p50_ns: w.p50_ns,
        wake_p99_ns: w.p99_ns,
        wake_max_ns: w.max_ns,
        exec_p99_ns: x.p99_ns,
        exec_max_ns: x.max_ns,
        rms_e_nm: metrics.rms_e().unwrap_or(0.0),
    };
    *seq += 1;
    match ports.timing_pub.loan_uninit() {
        Ok(s) => {
            let _ = s.write_payload(summary).send();
            1
        }
        Err(_) => 0,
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
        "controller: {} / {}, {} cycles, {} commands, missed periods {}, overruns {}, late samples {}, cycles without a new sample {}, sensor seq gaps {}, rejected samples {}\n",
        r.mode,
        r.control_mode,
        r.cycles,
        r.commands,
        r.missed_periods,
        r.overruns,
        r.late_samples,
        r.cycles_without_new_sample,
        r.sensor_seq_gaps,
        r.rejected_samples
    );
    s += &format!("controller: real-time settings: {}\n", r.rt);
    s
}
