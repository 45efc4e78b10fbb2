//! Waiting for "the next tick or an event, whichever comes first" without a relative timeout.
//!
//! Why not `Listener::timed_wait`: iceoryx2 implements it with `SO_RCVTIMEO` on a socket, which the
//! kernel rounds up to whole jiffies (1-4 ms), and `WaitSet` rounds epoll timeouts up to whole ms.
//! A 1 kHz plant needs its tick on time, so it waits with `poll(2)` on two descriptors: an absolute,
//! periodic `timerfd` on CLOCK_MONOTONIC (the tick) and the iceoryx2 listener's descriptor (a
//! command arrived). Both are created before the loop; waiting allocates nothing.

use std::io;
use std::time::{Duration, Instant};

/// An absolute, periodic CLOCK_MONOTONIC timer (a `timerfd`).
#[derive(Debug)]
pub struct PeriodicTimer {
    fd: libc::c_int,
}

/// What woke [`wait_tick_or_event`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Wakeup {
    /// Timer expirations since the last read (0 = the timer did not fire; > 1 = ticks missed).
    pub ticks: u64,
    /// The event descriptor is readable.
    pub event: bool,
}

impl PeriodicTimer {
    /// First expiration at `first_ns` (absolute CLOCK_MONOTONIC), then every `period_ns`.
    pub fn new(first_ns: u64, period_ns: u64) -> io::Result<Self> {
        // SAFETY: plain syscalls on values we own; the fd is closed in Drop.
        unsafe {
            let fd = libc::timerfd_create(libc::CLOCK_MONOTONIC, libc::TFD_NONBLOCK | libc::TFD_CLOEXEC);
            if fd < 0 {
                return Err(io::Error::last_os_error());
            }
            let ts = |ns: u64| libc::timespec { tv_sec: (ns / 1_000_000_000) as _, tv_nsec: (ns % 1_000_000_000) as _ };
            let spec = libc::itimerspec { it_interval: ts(period_ns), it_value: ts(first_ns) };
            if libc::timerfd_settime(fd, libc::TFD_TIMER_ABSTIME, &spec, std::ptr::null_mut()) != 0 {
                let e = io::Error::last_os_error();
                libc::close(fd);
                return Err(e);
            }
            Ok(Self { fd })
        }
    }

    /// Read and reset the expiration count (non-blocking; 0 if none).
    fn take_ticks(&self) -> u64 {
        let mut n: u64 = 0;
        // SAFETY: reading 8 bytes into a u64 we own.
        let r = unsafe { libc::read(self.fd, (&mut n as *mut u64).cast(), 8) };
        if r == 8 { n } else { 0 }
    }
}

impl Drop for PeriodicTimer {
    fn drop(&mut self) {
        // SAFETY: we own the fd.
        unsafe { libc::close(self.fd) };
    }
}

/// Block until the timer fires or `event_fd` becomes readable (or a signal interrupts: then both
/// fields are empty and the caller checks its termination flag). Allocation-free.
pub fn wait_tick_or_event(timer: &PeriodicTimer, event_fd: libc::c_int) -> Wakeup {
    let mut fds = [
        libc::pollfd { fd: timer.fd, events: libc::POLLIN, revents: 0 },
        libc::pollfd { fd: event_fd, events: libc::POLLIN, revents: 0 },
    ];
    // SAFETY: fds is a valid array of two pollfd.
    let r = unsafe { libc::poll(fds.as_mut_ptr(), 2, -1) };
    if r <= 0 {
        return Wakeup::default();
    }
    let ticks = if fds[0].revents & libc::POLLIN != 0 { timer.take_ticks() } else { 0 };
    Wakeup { ticks, event: fds[1].revents & libc::POLLIN != 0 }
}

/// The lockstep hand-off's bounded spin: how long a lockstep process polls for its peer's answer,
/// yielding the CPU between polls, before it sleeps between polls. A peer's work per step is far
/// shorter than the bound (the paper's joint: a few µs; the Panda's plant tick: 38 µs), so the spin
/// nearly always ends with the answer; a peer that is gone or slow costs at most this much CPU per
/// wait before the process sleeps.
pub const LOCKSTEP_SPIN: Duration = Duration::from_micros(200);

/// After [`LOCKSTEP_SPIN`], a lockstep wait sleeps this long before its next poll, doubling up
/// to [`LOCKSTEP_POLL_MAX`].
pub const LOCKSTEP_POLL_MIN: Duration = Duration::from_micros(20);

/// The longest sleep between two polls of a lockstep wait: what an answer that comes after the
/// spin can be late by, and the idle cost of a wait whose peer is gone or stopped (one poll a
/// millisecond, a few µs of CPU each).
pub const LOCKSTEP_POLL_MAX: Duration = Duration::from_millis(1);

/// Poll `ready` until it holds or `bound` has passed, yielding the CPU between polls (a process
/// that shares the CPU, the logger, runs meanwhile); whether it held. Allocation-free.
pub fn spin_until(bound: Duration, mut ready: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    loop {
        if ready() {
            return true;
        }
        if start.elapsed() >= bound {
            return false;
        }
        std::thread::yield_now();
    }
}

/// The lockstep hand-off: wait up to `timeout` for `ready` (the peer's sample is there) by polling
/// alone — [`LOCKSTEP_SPIN`] of polls with yields, then polls between sleeps of
/// [`LOCKSTEP_POLL_MIN`] doubling to [`LOCKSTEP_POLL_MAX`]; whether it held.
///
/// Why no event: an iceoryx2 event is a datagram on a Unix socket; notifying it and draining it
/// cost the two peers four to five syscalls a period, most of a one-joint lockstep period
/// (BENCHMARKS.md, "Lockstep hand-off"), and a waiter in the spin never needed the wake-up. A
/// lockstep process therefore opens no listener; the peers still notify, for any other listener
/// (an external driver's, docs/DRIVER.md), which costs nothing when there is none.
/// Allocation-free.
pub fn lockstep_wait(timeout: Duration, mut ready: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    if spin_until(LOCKSTEP_SPIN.min(timeout), &mut ready) {
        return true;
    }
    let mut nap = LOCKSTEP_POLL_MIN;
    loop {
        let left = timeout.saturating_sub(start.elapsed());
        if left.is_zero() {
            return ready();
        }
        std::thread::sleep(nap.min(left));
        if ready() {
            return true;
        }
        nap = (nap * 2).min(LOCKSTEP_POLL_MAX);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::clock::monotonic_ns;

    #[test]
    fn a_lockstep_wait_ends_when_ready_or_at_its_timeout() {
        // Ready at once: no wait at all.
        let t = Instant::now();
        assert!(lockstep_wait(Duration::from_secs(5), || true));
        assert!(t.elapsed() < Duration::from_millis(100));
        // Never ready: false, after the timeout and not much more (the last nap is cut to it).
        let t = Instant::now();
        assert!(!lockstep_wait(Duration::from_millis(30), || false));
        let waited = t.elapsed();
        assert!(waited >= Duration::from_millis(30) && waited < Duration::from_millis(500), "{waited:?}");
        // Ready after the spin: found by the first poll after it, not a poll later.
        let t = Instant::now();
        let due = Duration::from_millis(5);
        let mut polls_after_due = 0;
        assert!(lockstep_wait(Duration::from_secs(5), || {
            let now = t.elapsed() >= due;
            polls_after_due += u32::from(now);
            now
        }));
        assert_eq!(polls_after_due, 1, "the first poll after it was ready returned");
        assert!(t.elapsed() < Duration::from_millis(200), "{:?}", t.elapsed());
    }

    /// The idle cost of a wait whose peer never answers: after its spin it sleeps between polls,
    /// so 300 ms of it polls about 300 times (naps doubling from 20 µs to 1 ms), never thousands.
    #[test]
    fn a_lockstep_wait_sleeps_between_polls_after_its_spin() {
        let t = Instant::now();
        let mut polls = 0u32;
        assert!(!lockstep_wait(Duration::from_millis(300), || {
            polls += u32::from(t.elapsed() >= LOCKSTEP_SPIN);
            false
        }));
        assert!(polls <= 310, "{polls} polls after the spin in 300 ms");
        assert!(polls >= 50, "{polls}: it did poll while it slept");
    }

    #[test]
    fn timer_ticks_on_its_absolute_grid() {
        let t0 = monotonic_ns() + 2_000_000;
        let timer = PeriodicTimer::new(t0, 1_000_000).unwrap();
        // An fd that never becomes readable: the read end of a pipe nobody writes.
        let mut p = [0; 2];
        assert_eq!(unsafe { libc::pipe(p.as_mut_ptr()) }, 0);
        let mut ticks = 0;
        while ticks < 5 {
            let w = wait_tick_or_event(&timer, p[0]);
            assert!(!w.event);
            ticks += w.ticks;
        }
        assert!(monotonic_ns() >= t0 + 4_000_000);
        unsafe {
            libc::close(p[0]);
            libc::close(p[1]);
        }
    }
}
