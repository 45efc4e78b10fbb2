//! The OS floor of the controller's loop: the same thread settings (CPU, SCHED_FIFO priority,
//! mlockall, CPU latency request, stack prefault), the same deadline grid (whole periods + the
//! phase offset), the same absolute-deadline sleep and the same skip-and-count rule,
//! with an empty cycle — a cyclictest equivalent measured the way the controller measures itself.
//! `flexjoint bench floor` runs it; comparing the controller's wake-up latency with this floor,
//! measured side by side, says how much of the latency is ours and how much the machine's.

use flexjoint_common::config::Config;
use flexjoint_common::signals::termination_requested;
use flexjoint_common::timing::{Percentiles, new_histogram};
use flexjoint_rt::runner::{Clock, Grid, MonotonicClock, run_periodic};
use flexjoint_rt::session::{RtReport, RtSession};
use hdrhistogram::Histogram;
use std::ops::ControlFlow;

/// What the floor measured.
#[derive(Debug, Clone)]
pub struct FloorRun {
    /// Wake-up latency (actual wake − deadline) [ns].
    pub wake_latency: Histogram<u64>,
    /// Period (wake − previous wake) [ns].
    pub period: Histogram<u64>,
    /// Cycles run.
    pub cycles: u64,
    /// Deadlines skipped because a wake-up came later than the next one.
    pub missed_periods: u64,
    /// Settings obtained and refused.
    pub rt: RtReport,
}

impl FloorRun {
    /// Wake-up latency percentiles.
    pub fn wake(&self) -> Percentiles {
        Percentiles::of(&self.wake_latency)
    }
}

/// Run the empty loop for `seconds` with the controller's settings from `cfg` (ends early on
/// SIGINT/SIGTERM).
pub fn run_floor(cfg: &Config, seconds: f64) -> FloorRun {
    let mut rt = RtSession::start(cfg.realtime.lock_memory, cfg.realtime.cpu_latency_request_us());
    let mut wake_latency = new_histogram();
    let mut period = new_histogram();
    rt.enter_loop(cfg.realtime.controller_cpu, Some(cfg.realtime.controller_priority));
    let period_ns = (cfg.timing.period_s * 1e9).round() as u64;
    let cycles_wanted = (seconds / cfg.timing.period_s).round() as u64;
    let (mut cycles, mut prev) = (0u64, 0u64);
    // The controller's own grid: whole periods plus its phase offset (the plant publishes on whole
    // milliseconds). Not on the whole millisecond itself: with HZ = 250 every fourth such deadline
    // coincides with the scheduler tick, which cost the floor +0.7 us at p50 against cyclictest
    // (whose deadlines are not aligned); the controller never wakes there either.
    let phase_ns = (cfg.timing.controller_phase_offset_s * 1e9).round() as u64;
    let clock = MonotonicClock;
    let now = clock.now_ns();
    let mut grid = Grid::after((now / period_ns + 1) * period_ns, phase_ns, period_ns, now + period_ns);
    if cycles_wanted > 0 && termination_requested().is_none() {
        run_periodic(&mut grid, &clock, |wake, _| {
            wake_latency.saturating_record(wake.latency_ns());
            if prev != 0 {
                period.saturating_record(wake.at_ns - prev);
            }
            prev = wake.at_ns;
            cycles += 1;
            if cycles >= cycles_wanted || termination_requested().is_some() {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        });
    }
    let missed = grid.missed();
    FloorRun { wake_latency, period, cycles, missed_periods: missed, rt: rt.report().clone() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_runs_its_cycles_on_the_period() {
        let mut cfg = Config::default();
        cfg.realtime.lock_memory = false;
        let f = run_floor(&cfg, 0.2);
        assert_eq!(f.cycles, 200);
        let p = Percentiles::of(&f.period);
        // The median period is the period, whatever the scheduling (absolute deadlines).
        assert!((p.p50_ns as f64 - 1e6).abs() < 5e4, "{p:?}");
    }
}
