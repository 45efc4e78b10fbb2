//! The timing rules every periodic loop shares, with the clock injected.
//!
//! Why injected: the rules that make a loop real-time — sleep to an absolute deadline, skip (and
//! count) the periods a late wake-up or an overrun has already lost instead of catching up in a
//! burst, measure the wake-up latency against the deadline — are where the stack's fault
//! behaviours live (a stale sensor, a late sample, a silent plant, an overrun; docs/FAULTS.md).
//! With the time read through a [`Clock`], those behaviours are unit tests with a [`MockClock`]
//! (the idea of copper-rs' `RobotClock::mock`) instead of only end-to-end runs on wall time.
//! Production uses [`MonotonicClock`]: CLOCK_MONOTONIC and `clock_nanosleep(TIMER_ABSTIME)`, which
//! allocate nothing and take no lock.

use flexjoint_common::clock;
use std::cell::Cell;
use std::ops::ControlFlow;

/// The time source of a loop [ns on one monotonic time line].
pub trait Clock {
    /// The current time.
    fn now_ns(&self) -> u64;
    /// Sleep until the absolute instant `t_ns`; returns at once if it has passed.
    fn sleep_until_ns(&self, t_ns: u64);
}

/// CLOCK_MONOTONIC with absolute-deadline sleep: the production clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    #[inline]
    fn now_ns(&self) -> u64 {
        clock::monotonic_ns()
    }
    #[inline]
    fn sleep_until_ns(&self, t_ns: u64) {
        clock::sleep_until_ns(t_ns);
    }
}

/// A clock that moves only when told: a sleep jumps to its deadline (plus a scripted lateness),
/// [`MockClock::advance`] models work. For tests of the timing rules.
#[derive(Debug, Default)]
pub struct MockClock {
    now: Cell<u64>,
    late_every: Cell<u64>,
    late_next: Cell<u64>,
}

impl MockClock {
    /// A mock clock reading `start_ns`.
    pub fn new(start_ns: u64) -> Self {
        Self { now: Cell::new(start_ns), ..Default::default() }
    }
    /// Let time pass (work being done).
    pub fn advance(&self, ns: u64) {
        self.now.set(self.now.get() + ns);
    }
    /// Every sleep wakes `ns` after its deadline (the OS's wake-up latency).
    pub fn wake_late_always(&self, ns: u64) {
        self.late_every.set(ns);
    }
    /// The next sleep only wakes `ns` late (on top of [`MockClock::wake_late_always`]): a stall.
    pub fn wake_late_once(&self, ns: u64) {
        self.late_next.set(ns);
    }
}

impl Clock for MockClock {
    fn now_ns(&self) -> u64 {
        self.now.get()
    }
    fn sleep_until_ns(&self, t_ns: u64) {
        let late = self.late_every.get() + self.late_next.replace(0);
        self.now.set(self.now.get().max(t_ns) + late);
    }
}

/// One wake-up on a [`Grid`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    /// The deadline slept to.
    pub deadline_ns: u64,
    /// When the loop actually woke.
    pub at_ns: u64,
}

impl Wake {
    /// Wake-up latency: actual wake − deadline.
    pub fn latency_ns(&self) -> u64 {
        self.at_ns.saturating_sub(self.deadline_ns)
    }
}

/// An absolute-deadline period grid `d_k = anchor + offset + k T` with skip-and-count.
///
/// A deadline is never moved relative to the grid, so there is no drift; a deadline already in
/// the past when the loop comes back (an overrun, a late wake-up, a stall) is skipped and counted
/// as missed, never run late in a catch-up burst.
#[derive(Debug, Clone)]
pub struct Grid {
    next_ns: u64,
    period_ns: u64,
    missed: u64,
    longest: Stall,
}

/// The longest run of consecutive deadlines a [`Grid`] skipped, and where it began.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stall {
    /// Deadlines skipped in a row (0: none ever).
    pub periods: u64,
    /// The first skipped deadline [ns, the grid's clock].
    pub from_ns: u64,
}

impl Grid {
    /// The grid through `anchor_ns + offset_ns` with period `period_ns`, starting at its first
    /// deadline after `now_ns`. Panics on a zero period (the config refuses one).
    pub fn after(anchor_ns: u64, offset_ns: u64, period_ns: u64, now_ns: u64) -> Self {
        assert!(period_ns > 0, "a grid needs a period");
        let mut next_ns = anchor_ns + offset_ns;
        if next_ns <= now_ns {
            next_ns += ((now_ns - next_ns) / period_ns + 1) * period_ns;
        }
        Self { next_ns, period_ns, missed: 0, longest: Stall::default() }
    }

    /// The deadline the loop sleeps to next.
    pub fn next_ns(&self) -> u64 {
        self.next_ns
    }

    /// The period [ns].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Deadlines skipped so far.
    pub fn missed(&self) -> u64 {
        self.missed
    }

    /// The longest run of deadlines skipped at once so far (a stall of the loop or the host).
    pub fn longest_stall(&self) -> Stall {
        self.longest
    }

    #[inline]
    fn skipped(&mut self, from_ns: u64, skipped: u64) {
        self.missed += skipped;
        if skipped > self.longest.periods {
            self.longest = Stall { periods: skipped, from_ns };
        }
    }

    /// Sleep to the next deadline; the wake-up as it happened.
    #[inline]
    pub fn wait(&self, clock: &impl Clock) -> Wake {
        clock.sleep_until_ns(self.next_ns);
        Wake { deadline_ns: self.next_ns, at_ns: clock.now_ns() }
    }

    /// The current deadline is served: move to the first deadline after `now_ns`, counting the
    /// ones skipped on the way. Returns how many were skipped (0 when the loop is on time).
    #[inline]
    pub fn advance(&mut self, now_ns: u64) -> u64 {
        self.next_ns += self.period_ns;
        let skipped = if self.next_ns <= now_ns { (now_ns - self.next_ns) / self.period_ns + 1 } else { 0 };
        self.skipped(self.next_ns, skipped);
        self.next_ns += skipped * self.period_ns;
        skipped
    }

    /// `due` ≥ 1 deadlines have passed at once (a kernel timer's expiration count): the newest
    /// is served, the others skipped and counted. Returns the deadline served.
    #[inline]
    pub fn take(&mut self, due: u64) -> u64 {
        let skipped = due.saturating_sub(1);
        let served = self.next_ns + skipped * self.period_ns;
        self.skipped(self.next_ns, skipped);
        self.next_ns = served + self.period_ns;
        served
    }

    /// The index k of the next deadline, counted from `first_ns` (its k = 0).
    pub fn index_from(&self, first_ns: u64) -> u64 {
        (self.next_ns - first_ns) / self.period_ns
    }
}

/// The one periodic loop of the stack: sleep to each deadline of `grid`, run the node's `on_tick`
/// (given the wake-up and the grid, for its missed count), then move to the next deadline,
/// skipping and counting the ones already gone, until `on_tick` breaks with the run's end.
///
/// The node's start (finding its grid) and stop (its report) are its own; everything between is
/// here, so no loop repeats these rules. Allocation-free; no lock.
#[inline]
pub fn run_periodic<E>(
    grid: &mut Grid,
    clock: &impl Clock,
    mut on_tick: impl FnMut(Wake, &Grid) -> ControlFlow<E>,
) -> E {
    loop {
        let wake = grid.wait(clock);
        if let ControlFlow::Break(end) = on_tick(wake, grid) {
            return end;
        }
        grid.advance(clock.now_ns());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: u64 = 1_000_000;

    #[test]
    fn the_first_deadline_is_the_first_grid_point_after_now() {
        assert_eq!(Grid::after(10 * T, 125_000, T, 0).next_ns(), 10 * T + 125_000);
        // Now is past the anchor: whole periods are added, the phase is kept.
        assert_eq!(Grid::after(10 * T, 125_000, T, 12 * T + 500_000).next_ns(), 13 * T + 125_000);
        // Exactly on a grid point: that point has passed.
        assert_eq!(Grid::after(0, 0, T, 3 * T).next_ns(), 4 * T);
    }

    #[test]
    fn an_on_time_loop_misses_nothing_and_never_drifts() {
        let clock = MockClock::new(0);
        clock.wake_late_always(30_000);
        let mut grid = Grid::after(0, 0, T, 0);
        for k in 1..=1000 {
            let w = grid.wait(&clock);
            assert_eq!(w.deadline_ns, k * T, "deadlines stay on the grid");
            assert_eq!(w.latency_ns(), 30_000);
            clock.advance(200_000); // the cycle's work
            assert_eq!(grid.advance(clock.now_ns()), 0);
        }
        assert_eq!(grid.missed(), 0);
    }

    #[test]
    fn an_overrun_skips_and_counts_the_lost_periods_without_a_burst() {
        let clock = MockClock::new(0);
        let mut grid = Grid::after(0, 0, T, 0);
        let w = grid.wait(&clock);
        assert_eq!(w.at_ns, T);
        clock.advance(3 * T + 400_000); // this cycle ran 3.4 periods
        // Deadlines 2T, 3T, 4T are gone; the next one is 5T, not 2T (no catch-up burst).
        assert_eq!(grid.advance(clock.now_ns()), 3);
        assert_eq!(grid.next_ns(), 5 * T);
        assert_eq!(grid.missed(), 3);
        assert_eq!(grid.longest_stall(), Stall { periods: 3, from_ns: 2 * T });
        // A shorter stall later adds to the count but is not the longest.
        assert_eq!(grid.advance(7 * T), 2);
        assert_eq!(grid.missed(), 5);
        assert_eq!(grid.longest_stall(), Stall { periods: 3, from_ns: 2 * T });
        // A longer one is.
        assert_eq!(grid.advance(20 * T + 1), 12);
        assert_eq!(grid.longest_stall(), Stall { periods: 12, from_ns: 9 * T });
    }

    #[test]
    fn a_late_wake_up_is_measured_against_its_deadline_and_skips_what_it_lost() {
        let clock = MockClock::new(0);
        let mut grid = Grid::after(0, 0, T, 0);
        clock.wake_late_once(2 * T + 50_000); // the OS woke us 2.05 periods late
        let w = grid.wait(&clock);
        assert_eq!((w.deadline_ns, w.latency_ns()), (T, 2 * T + 50_000));
        assert_eq!(grid.advance(clock.now_ns()), 2);
        assert_eq!(grid.next_ns(), 4 * T);
        // The next wake is on time again.
        assert_eq!(grid.wait(&clock).latency_ns(), 0);
    }

    #[test]
    fn a_deadline_met_exactly_at_its_end_is_skipped_not_run_late() {
        let mut grid = Grid::after(0, 0, T, 0);
        // Work ended exactly on the following deadline: it has passed.
        assert_eq!(grid.advance(2 * T), 1);
        assert_eq!(grid.next_ns(), 3 * T);
    }

    #[test]
    fn the_periodic_runner_ticks_on_the_grid_skips_after_an_overrun_and_ends_when_told() {
        let clock = MockClock::new(0);
        let mut grid = Grid::after(0, 0, T, 0);
        let mut wakes = Vec::new();
        let end = run_periodic(&mut grid, &clock, |w, g| {
            wakes.push((w.deadline_ns, g.missed()));
            if wakes.len() == 3 {
                clock.advance(2 * T + 1); // the third tick overruns two periods
            }
            if wakes.len() == 5 { ControlFlow::Break("done") } else { ControlFlow::Continue(()) }
        });
        assert_eq!(end, "done");
        assert_eq!(wakes, [(T, 0), (2 * T, 0), (3 * T, 0), (6 * T, 2), (7 * T, 2)]);
    }

    #[test]
    fn a_timer_count_serves_the_newest_deadline_and_counts_the_rest() {
        let mut grid = Grid::after(0, 0, T, 0);
        assert_eq!(grid.take(1), T);
        assert_eq!((grid.next_ns(), grid.missed()), (2 * T, 0));
        // Four expirations at once: 2T, 3T and 4T are skipped, 5T is served.
        assert_eq!(grid.take(4), 5 * T);
        assert_eq!((grid.next_ns(), grid.missed()), (6 * T, 3));
        assert_eq!(grid.index_from(T), 5);
    }
}
