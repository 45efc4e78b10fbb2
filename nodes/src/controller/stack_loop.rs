//! The controller's two loops, written once for every stack: the real-time loop (the plant's grid,
//! the timing rules of docs/FAULTS.md) and the lockstep loop (every sample answered in order).
//!
//! Why one place: the one-joint controller and an arm's (`crate::arm::controller`) differ only in
//! their samples and their control law; the rules — the first sample fixes the grid, a bounded
//! wait for a late sample, zero torque once the sensor is stale, the run ended when the plant
//! falls silent, what the execution time includes, when a cycle is an overrun — must not. A stack
//! says what differs through [`StackCycle`]; the loops here say everything else.

use super::companion::{CompanionLink, CycleRecord, ToCompanion};
use super::{ControllerError, ControllerOptions, CycleProbe, LOCKSTEP_NO_TUNING, LoopHistograms, LoopRules};
use super::{LoopState, SENSOR_POLL_NS};
use flexjoint_common::clock::monotonic_ns;
use flexjoint_common::report::ControllerEnd;
use flexjoint_common::signals::termination_requested;
use flexjoint_ipc::events::EventLog;
use flexjoint_rt::runner::{Clock, Grid, run_periodic};
use std::ops::ControlFlow;
use std::time::Duration;

/// What a stack's controller brings to the loops: its samples, its control law, its ports.
pub(crate) trait StackCycle {
    /// The sensor sample.
    type Sample: Copy;
    /// What one cycle computed, not yet published (the command and the state).
    type Output;
    /// Every sample received since the last call, counted into `st` (sequence gaps, rejected
    /// ones); the newest usable one (a SHUTDOWN sample is always usable).
    fn newest_sensor(&mut self, st: &mut LoopState) -> Option<Self::Sample>;
    /// The next received sample in order, counted into `st` (lockstep).
    fn next_sensor(&mut self, st: &mut LoopState) -> Option<Self::Sample>;
    /// The sample's CLOCK_MONOTONIC stamp [ns].
    fn stamp_ns(s: &Self::Sample) -> u64;
    /// True for the plant's last sample.
    fn is_shutdown(s: &Self::Sample) -> bool;
    /// Connect to the peers' ports before the first cycle (not lazily inside its sends).
    fn connect_peers(&mut self);
    /// Run the control law on `s` (time `now_ns` for the stamps).
    fn compute(&mut self, s: &Self::Sample, now_ns: u64) -> Self::Output;
    /// Publish what [`Self::compute`] made, with the cycle's wake-up latency and execution time
    /// (0 in lockstep), and feed the metrics and the trace; the loans taken and the tracking error
    /// the live summary follows [Nm].
    fn publish(&mut self, out: Self::Output, s: &Self::Sample, wake_latency_ns: u64, exec_ns: u64) -> (u64, f64);
    /// The sensor is stale: publish zero torque, flagged, answering `last_seq`, and restart the
    /// control law bumplessly; the loans taken.
    fn stale(&mut self, last_seq: u64, now_ns: u64) -> u64;
    /// After each real-time cycle: the parameter requests and what the companion finished
    /// (`companion`: None without one); the loans taken.
    fn after_cycle(&mut self, companion: Option<(&mut CompanionLink, &mut EventLog)>, now_ns: u64) -> u64;
    /// Refuse every pending parameter request with `why` (lockstep); the loans taken.
    fn refuse_requests(&mut self, why: &str) -> u64;
    /// Sleep until the plant's sensor event or `timeout` (lockstep).
    fn wait_for_sensor(&mut self, timeout: Duration);
}

/// The real-time loop on the plant's grid: `clock` for time and sleep, `body` for the stack.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_realtime<C: Clock, S: StackCycle>(
    rules: LoopRules,
    clock: &C,
    body: &mut S,
    st: &mut LoopState,
    hist: &mut LoopHistograms,
    mut companion: Option<(&mut CompanionLink, &mut EventLog)>,
    probe: &mut impl CycleProbe,
) -> Result<ControllerEnd, ControllerError> {
    // The first sample fixes the grid.
    let give_up = clock.now_ns() + rules.connect_timeout_ns;
    let first = loop {
        if let Some(sig) = termination_requested() {
            return Ok(ControllerEnd::Signal(sig));
        }
        if let Some(s) = body.newest_sensor(st) {
            break s;
        }
        if clock.now_ns() > give_up {
            return Err(ControllerError::NoPlant(rules.connect_timeout_ns as f64 / 1e9));
        }
        clock.sleep_until_ns(clock.now_ns() + 200_000);
    };
    if S::is_shutdown(&first) {
        return Ok(ControllerEnd::PlantShutdown);
    }
    body.connect_peers();
    let mut grid = Grid::after(S::stamp_ns(&first), rules.phase_ns, rules.period_ns, clock.now_ns());
    let mut silent_cycles = 0u64;
    let mut prev_wake = 0u64;
    let end = run_periodic(&mut grid, clock, |wake, grid| {
        probe.begin();
        let mut loans = 0;
        let (wake_ns, wake_latency) = (wake.at_ns, wake.latency_ns());
        hist.wake_latency.saturating_record(wake_latency);
        if prev_wake != 0 {
            hist.period.saturating_record(wake_ns - prev_wake);
        }
        prev_wake = wake_ns;
        if let Some(sig) = termination_requested() {
            probe.end(loans);
            return ControlFlow::Break(ControllerEnd::Signal(sig));
        }
        let mut newest = body.newest_sensor(st);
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
                newest = body.newest_sensor(st);
            }
            if newest.is_some() {
                st.late_samples += 1;
            }
            waited = clock.now_ns() - wait_start;
        }
        let mut record =
            CycleRecord { wake_latency_ns: wake_latency, exec_ns: None, e_nm: None, cycles: 0, missed_periods: 0 };
        match newest {
            Some(s) if S::is_shutdown(&s) => {
                probe.end(loans);
                return ControlFlow::Break(ControllerEnd::PlantShutdown);
            }
            Some(s) => {
                silent_cycles = 0;
                let out = body.compute(&s, clock.now_ns());
                let published = clock.now_ns();
                // Execution: wake -> command computed, minus any wait for a late sample. An
                // overrun is judged on the whole, wait included.
                let exec = (published - wake_ns).saturating_sub(waited);
                let (l, e) = body.publish(out, &s, wake_latency, exec);
                loans += l;
                hist.exec.saturating_record(exec);
                hist.sensor_age.saturating_record(published.saturating_sub(S::stamp_ns(&s)));
                if published - wake_ns > rules.period_ns {
                    st.overruns += 1;
                }
                (record.exec_ns, record.e_nm) = (Some(exec), Some(e));
            }
            None => {
                st.no_new_sample += 1;
                silent_cycles += 1;
                if silent_cycles > rules.silence_limit {
                    probe.end(loans);
                    return ControlFlow::Break(ControllerEnd::PlantSilent(
                        rules.silence_limit as f64 * rules.period_ns as f64 / 1e9,
                    ));
                }
                if silent_cycles >= rules.stale_after {
                    // Stale sensor: zero torque, flagged, every cycle; restart bumplessly when
                    // samples come back.
                    loans += body.stale(st.last_seq.unwrap_or(0), clock.now_ns());
                    st.stale_cycles += 1;
                }
            }
        }
        st.cycles += 1;
        if let Some((link, _)) = companion.as_mut() {
            (record.cycles, record.missed_periods) = (st.cycles, grid.missed());
            link.push(ToCompanion::Cycle(record));
        }
        loans += body.after_cycle(companion.as_mut().map(|(l, g)| (&mut **l, &mut **g)), clock.now_ns());
        probe.end(loans);
        if rules.max_cycles.is_some_and(|m| st.cycles >= m) {
            return ControlFlow::Break(ControllerEnd::CycleLimit);
        }
        ControlFlow::Continue(())
    });
    st.missed = grid.missed();
    Ok(end)
}

/// The lockstep loop: wait for the sensor event, answer every sample in order, never look at the
/// clock (but for the silence bound).
pub(crate) fn run_lockstep<S: StackCycle>(
    opts: &ControllerOptions,
    body: &mut S,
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
        while let Some(s) = body.next_sensor(st) {
            got_any = true;
            if S::is_shutdown(&s) {
                return Ok(ControllerEnd::PlantShutdown);
            }
            if !connected {
                body.connect_peers();
                connected = true;
            }
            probe.begin();
            let out = body.compute(&s, monotonic_ns());
            let (loans, _) = body.publish(out, &s, 0, 0);
            st.cycles += 1;
            probe.end(loans);
            if opts.max_cycles.is_some_and(|m| st.cycles >= m) {
                return Ok(ControllerEnd::CycleLimit);
            }
        }
        // Live tuning needs the companion of a real-time run; a lockstep run refuses, saying so.
        body.refuse_requests(LOCKSTEP_NO_TUNING);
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
        body.wait_for_sensor(Duration::from_millis(50));
    }
}
