//! The controller's two loops: the real-time loop (the plant's grid, the timing rules of
//! docs/FAULTS.md) and the lockstep loop (every sample answered in order), for any number of
//! joints.
//!
//! The rules, in one place: the first sample fixes the grid; a bounded wait for a late sample
//! (kept out of the execution time); zero torque once the sensor is stale (restarted bumplessly
//! when samples return); the run ended when the plant falls silent; what the execution time
//! includes; when a cycle is an overrun. Time, the stop signal and the ports come in as arguments
//! ([`Clock`], `stop`, [`ControllerIo`]), so every rule is a unit test on a mock clock with a
//! scripted plant (below), for the paper's joint and the 7-joint Panda.

use super::companion::{CompanionLink, CycleRecord, ToCompanion, ToLoop};
use super::{ControllerError, ControllerOptions, CycleProbe, LoopHistograms};
use flexjoint_common::config::Config;
use flexjoint_common::metrics::TrackingAccumulator;
use flexjoint_common::report::ControllerEnd;
use flexjoint_common::samples::{
    ControllerState, JointSensorSample, MotorCommand, SampleCheck, SeqGaps, SolePublisher, command_flags, sensor_status,
};
use flexjoint_controller::ControlCycle;
use flexjoint_ipc::events::EventLog;
use flexjoint_rt::runner::{Clock, Grid, run_periodic};
use std::ops::ControlFlow;
use std::time::Duration;

/// The reply to a parameter change in a lockstep run.
pub(crate) const LOCKSTEP_NO_TUNING: &str =
    "parameter change refused: live tuning needs a real-time run (a lockstep run is a reproducible simulation)";

/// Poll step while waiting for a late sensor sample [ns].
pub(crate) const SENSOR_POLL_NS: u64 = 20_000;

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
    /// The latest wake-up [ns] and its actual time [ns, CLOCK_MONOTONIC].
    pub(crate) worst_wake: (u64, u64),
    /// The longest stall of the grid, and the plant's first sample stamp [ns] (the run's t = 0).
    pub(crate) longest_stall: flexjoint_rt::runner::Stall,
    pub(crate) first_stamp_ns: u64,
    /// One plant per controller: the sensor publisher followed, and the samples refused from
    /// any other.
    pub(crate) source: SolePublisher,
}

impl LoopState {
    /// Whether a sample of `publisher` comes from the plant this controller follows (the first
    /// it heard, while connected: `connected` asks); a sample of any other is counted, never used.
    #[inline]
    pub(crate) fn admit(&mut self, publisher: u128, connected: impl Fn(u128) -> bool) -> bool {
        self.source.admits(publisher, connected)
    }

    /// A second sensor source has been heard: the run must end ([`ControllerEnd::SecondSensorSource`]).
    #[inline]
    pub(crate) fn second_source(&self) -> bool {
        self.source.foreign > 0
    }

    /// Note one received sensor sample of the accepted publisher.
    #[inline]
    pub(crate) fn saw(&mut self, publisher: u128, seq: u64) {
        self.gaps.saw(publisher, seq);
        self.last_seq = Some(seq);
    }

    /// One received sample of `publisher`: refused if it is a second source, else counted,
    /// checked, and kept in `newest` if usable.
    #[inline]
    pub fn offer(
        &mut self,
        publisher: u128,
        connected: impl Fn(u128) -> bool,
        s: &JointSensorSample,
        newest: &mut Option<JointSensorSample>,
    ) {
        if !self.admit(publisher, connected) {
            return;
        }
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

/// What the loops need from the world besides the clock: the sensor samples in, the command and
/// state out, and (with a companion thread) the parameter and timing traffic. The process's
/// `Ports` in production; a scripted fake in the unit tests of the timing rules.
pub trait ControllerIo {
    /// Take every sensor sample received since the last call into `st` (sequence gaps,
    /// plausibility); the newest usable one.
    fn newest_sensor(&self, st: &mut LoopState) -> Option<JointSensorSample>;
    /// Publish command and state (and notify the plant); the loans taken.
    fn publish(&self, cmd: &MotorCommand, state: &ControllerState) -> u64;
    /// Connect to the peers' ports before the first cycle (not lazily inside its sends).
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
    /// Hand this cycle's parameter requests to the companion; the loans taken.
    fn forward_requests(&self, _link: &mut CompanionLink) {}
    /// Publish one thing the companion finished (a summary, a reply, a parameter state), stamped
    /// `now_ns`; the loans taken.
    fn publish_from_companion(&self, _m: &ToLoop, _now_ns: u64) -> u64 {
        0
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

/// What a loop works on, borrowed from the run: the control cycle, every joint's metrics and the
/// trace it feeds, its counters, the probe around each cycle.
pub(crate) struct CycleWork<'a, Pr: CycleProbe> {
    pub(crate) cycle: &'a mut ControlCycle,
    /// One per joint (none when no control law runs).
    pub(crate) metrics: &'a mut [TrackingAccumulator],
    /// The joint whose error the live summary follows.
    pub(crate) summary_joint: usize,
    pub(crate) trace: &'a mut Vec<ControllerState>,
    pub(crate) st: &'a mut LoopState,
    pub(crate) probe: &'a mut Pr,
}

impl<Pr: CycleProbe> CycleWork<'_, Pr> {
    /// Publish what the cycle just computed, with its wake-up latency and execution time (0 in
    /// lockstep); then, the command being out, the metrics and trace and the next sample's
    /// preparation. The loans taken and the tracking error the live summary follows [Nm].
    #[inline]
    fn publish(
        &mut self,
        io: &impl ControllerIo,
        s: &JointSensorSample,
        wake_latency_ns: u64,
        exec_ns: u64,
    ) -> (u64, f64) {
        self.cycle.set_timing(wake_latency_ns, exec_ns);
        let (cmd, state) = self.cycle.last();
        let loans = io.publish(cmd, state);
        // A rejected input (the last output held) is not a control sample.
        if state.flags & command_flags::INPUT_REJECTED == 0 {
            for (i, m) in self.metrics.iter_mut().enumerate() {
                m.push(s.sim_time_s, state.e_nm[i], state.tau_m_nm[i]);
            }
        }
        if self.trace.len() < self.trace.capacity() {
            self.trace.push(*state);
        }
        let e = state.e_nm[self.summary_joint];
        self.cycle.prepare_next();
        (loans, e)
    }

    /// The sensor is stale: zero torque, flagged, answering `last_seq`, and a bumpless restart
    /// when samples return; the loans taken.
    fn stale(&mut self, io: &impl ControllerIo, last_seq: u64, now_ns: u64) -> u64 {
        let (cmd, state) = self.cycle.stale_command(last_seq, now_ns);
        let loans = io.publish(cmd, state);
        if self.trace.len() < self.trace.capacity() {
            self.trace.push(*state);
        }
        self.cycle.restart();
        loans
    }
}

/// After each real-time cycle: this cycle's parameter requests to the companion, and what it
/// finished published — or, for a retune, staged joint by joint and swapped in at this cycle
/// boundary once the last joint is there; the loans taken.
fn exchange_with_companion(
    io: &impl ControllerIo,
    cycle: &mut ControlCycle,
    link: &mut CompanionLink,
    log: &mut EventLog,
    now_ns: u64,
) -> u64 {
    io.forward_requests(link);
    let mut loans = 0;
    while let Some(m) = link.ready() {
        loans += match m {
            ToLoop::Retune { request_id, joint, last, controller, step_nm } => {
                cycle.stage(joint, controller);
                if last {
                    cycle.apply_staged();
                    cycle.set_step_nm(step_nm);
                    // Named by the command it first shapes: the seq of the next command.
                    link.push(ToCompanion::Applied { request_id, cycle: cycle.commands_issued() });
                }
                0
            }
            ToLoop::Log(e) => log.publish_prepared(e),
            other => io.publish_from_companion(&other, now_ns),
        };
    }
    loans
}

/// The real-time loop: the control cycle on the shared runner's [`Grid`], time from a [`Clock`],
/// samples through a [`ControllerIo`]. What it writes into (the counters) is [`LoopState`].
pub(crate) struct RealtimeLoop<'a, C: Clock, P: ControllerIo> {
    pub(crate) rules: LoopRules,
    pub(crate) clock: &'a C,
    pub(crate) stop: &'a dyn Fn() -> Option<i32>,
    pub(crate) io: &'a P,
    pub(crate) hist: &'a mut LoopHistograms,
    /// The companion thread's rings and the log its `/log` lines go to (None: no companion).
    pub(crate) companion: Option<(&'a mut CompanionLink, &'a mut EventLog)>,
}

impl<C: Clock, P: ControllerIo> RealtimeLoop<'_, C, P> {
    /// Run until the plant ends the run (or a signal, or the cycle limit).
    pub(crate) fn run(&mut self, mut w: CycleWork<'_, impl CycleProbe>) -> Result<ControllerEnd, ControllerError> {
        let (rules, clock, io) = (self.rules, self.clock, self.io);
        // The first sample fixes the grid.
        let give_up = clock.now_ns() + rules.connect_timeout_ns;
        let first = loop {
            if let Some(sig) = (self.stop)() {
                return Ok(ControllerEnd::Signal(sig));
            }
            let newest = io.newest_sensor(w.st);
            if w.st.second_source() {
                return Ok(ControllerEnd::SecondSensorSource);
            }
            if let Some(s) = newest {
                break s;
            }
            if clock.now_ns() > give_up {
                return Err(ControllerError::NoPlant(rules.connect_timeout_ns as f64 / 1e9));
            }
            clock.sleep_until_ns(clock.now_ns() + 200_000);
        };
        if is_shutdown(&first) {
            return Ok(ControllerEnd::PlantShutdown);
        }
        io.connect_peers();
        let mut grid = Grid::after(first.stamp_ns, rules.phase_ns, rules.period_ns, clock.now_ns());
        let mut silent_cycles = 0u64;
        let mut prev_wake = 0u64;
        let hist = &mut *self.hist;
        let stop = self.stop;
        let mut companion = self.companion.as_mut().map(|(l, g)| (&mut **l, &mut **g));
        let end = run_periodic(&mut grid, clock, |wake, grid| {
            w.probe.begin();
            let mut loans = 0;
            let (wake_ns, wake_latency) = (wake.at_ns, wake.latency_ns());
            hist.wake_latency.saturating_record(wake_latency);
            if wake_latency > w.st.worst_wake.0 {
                w.st.worst_wake = (wake_latency, wake_ns);
            }
            if prev_wake != 0 {
                hist.period.saturating_record(wake_ns - prev_wake);
            }
            prev_wake = wake_ns;
            if let Some(sig) = stop() {
                w.probe.end(loans);
                return ControlFlow::Break(ControllerEnd::Signal(sig));
            }
            let mut newest = io.newest_sensor(w.st);
            // Time spent waiting for a late plant sample: not the cycle's own work, so it is kept
            // out of the execution time (the late sample is counted in `late_samples`).
            let mut waited = 0u64;
            if newest.is_none() && rules.wait_ns > 0 {
                let wait_start = clock.now_ns();
                // The plant is late: poll for its sample in a bounded window (short absolute
                // sleeps, so the FIFO thread never spins), then give up on this cycle.
                let give_up = wake_ns + rules.wait_ns;
                while newest.is_none() && clock.now_ns() < give_up {
                    clock.sleep_until_ns(clock.now_ns() + SENSOR_POLL_NS);
                    newest = io.newest_sensor(w.st);
                }
                if newest.is_some() {
                    w.st.late_samples += 1;
                }
                waited = clock.now_ns() - wait_start;
            }
            if w.st.second_source() {
                w.probe.end(loans);
                return ControlFlow::Break(ControllerEnd::SecondSensorSource);
            }
            let mut record = CycleRecord {
                wake_latency_ns: wake_latency,
                exec_ns: None,
                e_nm: None,
                sensor_age_ns: None,
                cycles: 0,
                missed_periods: 0,
            };
            match newest {
                Some(s) if is_shutdown(&s) => {
                    w.probe.end(loans);
                    return ControlFlow::Break(ControllerEnd::PlantShutdown);
                }
                Some(s) => {
                    silent_cycles = 0;
                    w.cycle.run(&s, clock.now_ns());
                    let published = clock.now_ns();
                    // Execution: wake -> command computed, minus any wait for a late sample. An
                    // overrun is judged on the whole, wait included.
                    let exec = (published - wake_ns).saturating_sub(waited);
                    let (l, e) = w.publish(io, &s, wake_latency, exec);
                    loans += l;
                    hist.exec.saturating_record(exec);
                    let sensor_age = published.saturating_sub(s.stamp_ns);
                    hist.sensor_age.saturating_record(sensor_age);
                    if published - wake_ns > rules.period_ns {
                        w.st.overruns += 1;
                    }
                    (record.exec_ns, record.e_nm, record.sensor_age_ns) = (Some(exec), Some(e), Some(sensor_age));
                }
                None => {
                    w.st.no_new_sample += 1;
                    silent_cycles += 1;
                    if silent_cycles > rules.silence_limit {
                        w.probe.end(loans);
                        return ControlFlow::Break(ControllerEnd::PlantSilent(
                            rules.silence_limit as f64 * rules.period_ns as f64 / 1e9,
                        ));
                    }
                    if silent_cycles >= rules.stale_after {
                        // Stale sensor: zero torque, flagged, every cycle; restart bumplessly
                        // when samples come back.
                        loans += w.stale(io, w.st.last_seq.unwrap_or(0), clock.now_ns());
                        w.st.stale_cycles += 1;
                    }
                }
            }
            w.st.cycles += 1;
            if let Some((link, log)) = companion.as_mut() {
                (record.cycles, record.missed_periods) = (w.st.cycles, grid.missed());
                link.push(ToCompanion::Cycle(record));
                loans += exchange_with_companion(io, w.cycle, link, log, clock.now_ns());
            }
            w.probe.end(loans);
            if rules.max_cycles.is_some_and(|m| w.st.cycles >= m) {
                return ControlFlow::Break(ControllerEnd::CycleLimit);
            }
            ControlFlow::Continue(())
        });
        (w.st.missed, w.st.longest_stall, w.st.first_stamp_ns) = (grid.missed(), grid.longest_stall(), first.stamp_ns);
        Ok(end)
    }
}

/// True for the plant's last sample.
#[inline]
fn is_shutdown(s: &JointSensorSample) -> bool {
    s.status_bits().has(sensor_status::SHUTDOWN)
}

/// The lockstep loop: wait for the next sensor sample (polled, `lockstep_wait`), answer every
/// sample in order, never look at the clock (but for the silence bound).
pub(crate) fn run_lockstep<C: Clock>(
    opts: &ControllerOptions,
    clock: &C,
    stop: &dyn Fn() -> Option<i32>,
    io: &impl ControllerIo,
    mut w: CycleWork<'_, impl CycleProbe>,
) -> Result<ControllerEnd, ControllerError> {
    let mut last_sample = clock.now_ns();
    let mut connected = false;
    loop {
        if let Some(sig) = stop() {
            return Ok(ControllerEnd::Signal(sig));
        }
        let mut got_any = false;
        while let Some(s) = io.next_sensor(w.st) {
            got_any = true;
            if w.st.second_source() {
                return Ok(ControllerEnd::SecondSensorSource);
            }
            if is_shutdown(&s) {
                return Ok(ControllerEnd::PlantShutdown);
            }
            if !connected {
                io.connect_peers();
                connected = true;
            }
            w.probe.begin();
            w.cycle.run(&s, clock.now_ns());
            let (loans, _) = w.publish(io, &s, 0, 0);
            w.st.cycles += 1;
            w.probe.end(loans);
            if opts.max_cycles.is_some_and(|m| w.st.cycles >= m) {
                return Ok(ControllerEnd::CycleLimit);
            }
        }
        if w.st.second_source() {
            return Ok(ControllerEnd::SecondSensorSource);
        }
        // Live tuning needs the companion of a real-time run; a lockstep run refuses, saying so.
        io.refuse_requests(LOCKSTEP_NO_TUNING);
        let now = clock.now_ns();
        if got_any {
            last_sample = now;
        } else if (now - last_sample) as f64 > opts.connect_timeout_s * 1e9 {
            return if w.st.cycles == 0 {
                Err(ControllerError::NoPlant(opts.connect_timeout_s))
            } else {
                Ok(ControllerEnd::PlantSilent(opts.connect_timeout_s))
            };
        }
        io.wait_for_sensor(Duration::from_millis(50));
    }
}

/// The timing rules of docs/FAULTS.md that the controller's real-time loop applies, on a mock
/// clock with a scripted plant: no processes, no wall time, every instant exact. Each for the
/// paper's joint (N = 1) and the 7-joint Panda (N = 7).
#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::samples::per_joint;
    use flexjoint_rt::runner::MockClock;
    use std::cell::RefCell;
    use std::collections::VecDeque;
    use std::path::Path;

    const T: u64 = 1_000_000;
    /// The plant's first tick.
    const T0: u64 = 1_000_000_000;
    /// When a sample reaches the controller after its stamp (before the 125 us wake-up).
    const TRANSIT: u64 = 50_000;
    /// The cycle's own work, charged to the clock at each wake-up.
    const WORK: u64 = 10_000;
    const JOINT_COUNTS: [usize; 2] = [1, 7];

    fn config(joints: usize) -> Config {
        match joints {
            1 => Config::default(),
            _ => Config::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/panda.toml")).unwrap(),
        }
    }

    /// A scripted plant: samples of `n` joints become visible at their arrival instants on the
    /// mock clock.
    struct FakePlant<'a> {
        clock: &'a MockClock,
        n: usize,
        /// (arrival, publisher, sample); publisher 1 is the plant, connected throughout.
        pending: RefCell<VecDeque<(u64, u128, JointSensorSample)>>,
        published: RefCell<Vec<(MotorCommand, ControllerState)>>,
    }

    impl<'a> FakePlant<'a> {
        fn new(clock: &'a MockClock, n: usize) -> Self {
            Self { clock, n, pending: Default::default(), published: Default::default() }
        }
        /// Sample k stamped T0 + kT, arriving `TRANSIT + extra` later.
        fn tick(&self, k: u64, extra_delay_ns: u64) {
            self.push(k, self.sample(k), extra_delay_ns);
        }
        fn push(&self, k: u64, s: JointSensorSample, extra_delay_ns: u64) {
            self.push_from(1, k, s, extra_delay_ns);
        }
        fn push_from(&self, publisher: u128, k: u64, s: JointSensorSample, extra_delay_ns: u64) {
            self.pending.borrow_mut().push_back((T0 + k * T + TRANSIT + extra_delay_ns, publisher, s));
        }
        fn ticks(&self, ks: impl IntoIterator<Item = u64>) {
            for k in ks {
                self.tick(k, 0);
            }
        }
        fn shutdown_at(&self, k: u64) {
            let mut s = self.sample(k);
            s.status = sensor_status::SHUTDOWN;
            s.tau_nm[0] = f64::NAN;
            s.link_angle_rad[0] = f64::NAN;
            self.push(k, s, 0);
        }
        fn sample(&self, k: u64) -> JointSensorSample {
            JointSensorSample {
                seq: k,
                stamp_ns: T0 + k * T,
                sim_time_s: k as f64 * 1e-3,
                joint_count: self.n as u64,
                tau_nm: per_joint(&vec![0.5; self.n]),
                ..Default::default()
            }
        }
    }

    impl ControllerIo for FakePlant<'_> {
        fn newest_sensor(&self, st: &mut LoopState) -> Option<JointSensorSample> {
            let mut newest = None;
            let mut q = self.pending.borrow_mut();
            while q.front().is_some_and(|(at, _, _)| *at <= self.clock.now_ns()) {
                let (_, publisher, s) = q.pop_front().unwrap();
                st.offer(publisher, |id| id == 1, &s, &mut newest);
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
        let cfg = config(plant.n);
        let mut hist = LoopHistograms::new();
        let mut cycle = flexjoint_sim::setup::control_cycle(&cfg).unwrap();
        let mut metrics: Vec<TrackingAccumulator> = (0..plant.n).map(|_| TrackingAccumulator::for_run(&cfg)).collect();
        let mut st = LoopState::default();
        let never = || None;
        let mut lp = RealtimeLoop {
            rules: LoopRules::new(&cfg, opts),
            clock,
            stop: &never,
            io: plant,
            hist: &mut hist,
            companion: None,
        };
        let mut work = Work { clock, at, extra_ns, cycles: 0 };
        let end = lp.run(CycleWork {
            cycle: &mut cycle,
            metrics: &mut metrics,
            summary_joint: 0,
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
        for n in JOINT_COUNTS {
            let clock = MockClock::new(T0);
            clock.wake_late_always(40_000);
            let plant = FakePlant::new(&clock, n);
            plant.ticks(0..50);
            plant.shutdown_at(50);
            let out = run_on(&clock, &plant, &opts());
            assert_eq!(out.end.unwrap(), ControllerEnd::PlantShutdown);
            // Every cycle woke 40 us after t_k + 125 us and used sample k (the first one fixed the grid).
            // (the histogram keeps 3 significant digits: 40 us is recorded to within 0.1 %)
            let (lo, hi) = (out.hist.wake_latency.min(), out.hist.wake_latency.max());
            assert!(lo.abs_diff(40_000) <= 40 && hi.abs_diff(40_000) <= 40, "N = {n}: wake latency {lo}..{hi} ns");
            assert!(out.published.windows(2).all(|w| w[1].0.sensor_seq == w[0].0.sensor_seq + 1));
            assert_eq!((out.st.missed, out.st.overruns, out.st.late_samples, out.st.stale_cycles), (0, 0, 0, 0));
            assert!(out.published.iter().all(|(_, s)| s.exec_ns == WORK));
            assert!(out.published.iter().all(|(c, _)| c.joint_count == n as u64), "N = {n}: every joint commanded");
        }
    }

    #[test]
    fn a_stale_sensor_commands_zero_torque_flagged_every_cycle_and_recovers_bumplessly() {
        for n in JOINT_COUNTS {
            let clock = MockClock::new(T0);
            let plant = FakePlant::new(&clock, n);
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
            assert!(stale.iter().all(|(c, s)| c.tau_m_nm[..n].iter().all(|&t| t == 0.0)
                && c.joint_count == n as u64
                && s.flag_bits().has(command_flags::STALE_SENSOR)));
            // Commands resume, unflagged, on the first sample back.
            let after: Vec<_> = out.published.iter().filter(|(c, _)| c.sensor_seq >= 41).collect();
            assert_eq!(after.first().map(|(c, _)| c.sensor_seq), Some(41));
            assert!(after.iter().all(|(c, _)| !c.flag_bits().has(command_flags::STALE_SENSOR)));
        }
    }

    #[test]
    fn a_plant_gone_for_good_ends_the_run_after_one_second_of_silence() {
        for n in JOINT_COUNTS {
            let clock = MockClock::new(T0);
            let plant = FakePlant::new(&clock, n);
            plant.ticks(0..10);
            let out = run_on(&clock, &plant, &opts());
            assert_eq!(out.end.unwrap(), ControllerEnd::PlantSilent(1.0));
            // 1000 silent cycles are tolerated; the 1001st ends the run.
            assert_eq!(out.st.no_new_sample, 1001);
            assert_eq!(out.st.stale_cycles, 1000 - 5 + 1);
            // A shorter --connect-timeout shortens the limit.
            let clock = MockClock::new(T0);
            let plant = FakePlant::new(&clock, n);
            plant.ticks(0..10);
            let out = run_on(&clock, &plant, &ControllerOptions { connect_timeout_s: 0.25, ..opts() });
            assert_eq!(out.end.unwrap(), ControllerEnd::PlantSilent(0.25));
        }
    }

    #[test]
    fn a_late_sample_is_waited_for_within_the_window_and_kept_out_of_the_execution_time() {
        for n in JOINT_COUNTS {
            let clock = MockClock::new(T0);
            let plant = FakePlant::new(&clock, n);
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
    }

    #[test]
    fn an_overrun_is_counted_and_the_periods_it_lost_are_skipped_not_caught_up() {
        for n in JOINT_COUNTS {
            let clock = MockClock::new(T0);
            let plant = FakePlant::new(&clock, n);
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
    }

    #[test]
    fn a_shutdown_sample_with_non_finite_values_ends_the_run_without_a_cycle_on_it() {
        for n in JOINT_COUNTS {
            let clock = MockClock::new(T0);
            let plant = FakePlant::new(&clock, n);
            plant.ticks(0..5);
            plant.shutdown_at(5);
            let out = run_on(&clock, &plant, &opts());
            assert_eq!(out.end.unwrap(), ControllerEnd::PlantShutdown);
            assert_eq!(out.st.rejected, 0);
            assert!(out.published.iter().all(|(c, s)| c.sensor_seq < 5 && s.tau_nm[0].is_finite()));
        }
    }

    #[test]
    fn no_first_sample_within_the_connect_timeout_is_an_error_naming_the_plant() {
        for n in JOINT_COUNTS {
            let clock = MockClock::new(T0);
            let plant = FakePlant::new(&clock, n);
            let out = run_on(&clock, &plant, &ControllerOptions { connect_timeout_s: 0.5, ..opts() });
            assert!(matches!(out.end, Err(ControllerError::NoPlant(s)) if s == 0.5));
            assert!(clock.now_ns() >= T0 + 500_000_000, "it waited the whole timeout");
        }
    }

    #[test]
    fn a_second_sensor_source_is_refused_counted_and_ends_the_run() {
        for n in JOINT_COUNTS {
            let clock = MockClock::new(T0);
            let plant = FakePlant::new(&clock, n);
            // A second plant starts at tick 10: its own numbering from 0, plausible values, each
            // sample 10 us after the plant's (the queue is in arrival order).
            for k in 0..30 {
                plant.tick(k, 0);
                if k >= 10 {
                    let mut s = plant.sample(k - 10);
                    s.stamp_ns = T0 + k * T;
                    s.tau_nm = per_joint(&vec![50.0; n]);
                    plant.push_from(2, k, s, 10_000);
                }
            }
            let out = run_on(&clock, &plant, &opts());
            assert_eq!(out.end.unwrap(), ControllerEnd::SecondSensorSource, "N = {n}");
            assert_eq!(out.st.source.foreign, 1, "N = {n}: the run ends on the first refused sample");
            // No command answers the second source: the cycle that received the refused sample
            // (beside the plant's sample 10) ran no control law; every command answers 1..10
            // (sample 0 fixed the grid).
            let seqs: Vec<u64> = out.published.iter().map(|(c, _)| c.sensor_seq).collect();
            assert_eq!(seqs, (1..10).collect::<Vec<_>>(), "N = {n}");
            assert!(out.published.iter().all(|(_, s)| s.tau_nm[0] == 0.5));
            assert_eq!(out.st.gaps.gaps(), 0, "N = {n}: the second numbering is not taken as a gap");
        }
    }

    #[test]
    fn an_implausible_sample_of_the_plant_is_rejected_counted_and_never_used() {
        for n in JOINT_COUNTS {
            let clock = MockClock::new(T0);
            let plant = FakePlant::new(&clock, n);
            plant.ticks(0..5);
            let mut bad = plant.sample(5);
            bad.tau_nm[n - 1] = f64::NAN;
            plant.push(5, bad, 0);
            plant.ticks(6..10);
            plant.shutdown_at(10);
            let out = run_on(&clock, &plant, &opts());
            assert_eq!(out.end.unwrap(), ControllerEnd::PlantShutdown, "N = {n}");
            assert_eq!(out.st.rejected, 1, "N = {n}");
            assert_eq!(out.st.no_new_sample, 1, "N = {n}: its cycle had no usable sample");
            let seqs: Vec<u64> = out.published.iter().map(|(c, _)| c.sensor_seq).collect();
            assert_eq!(seqs, [1, 2, 3, 4, 6, 7, 8, 9], "N = {n}: (sample 0 fixed the grid)");
        }
    }
}
