//! CLOCK_MONOTONIC time and absolute-deadline sleep.
//!
//! Why not `std::thread::sleep` or iceoryx2's `Node::wait`: both are relative sleeps and drift
//! (measured 798-971 Hz for a "1 kHz" loop, see shared notes). `clock_nanosleep(TIMER_ABSTIME)`
//! sleeps to an absolute deadline, so a late wake-up never shifts the next one.

/// Nanoseconds per second.
pub const NS_PER_S: u64 = 1_000_000_000;

/// CLOCK_MONOTONIC now [ns].
#[inline]
pub fn monotonic_ns() -> u64 {
    read_clock(libc::CLOCK_MONOTONIC)
}

/// CLOCK_REALTIME now [ns since the Unix epoch].
pub fn realtime_ns() -> u64 {
    read_clock(libc::CLOCK_REALTIME)
}

#[inline]
fn read_clock(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: ts is a valid, writable timespec; both clocks exist on every Linux.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * NS_PER_S + ts.tv_nsec as u64
}

/// Sleep until CLOCK_MONOTONIC reaches `deadline_ns` (absolute). Signals that interrupt the sleep
/// (EINTR) resume it towards the same deadline. Returns at once if the deadline has passed.
#[inline]
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / NS_PER_S) as libc::time_t,
        tv_nsec: (deadline_ns % NS_PER_S) as libc::c_long,
    };
    // SAFETY: ts is valid; a null remainder is allowed with TIMER_ABSTIME.
    while unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, core::ptr::null_mut()) }
        == libc::EINTR
    {}
}

/// Maps CLOCK_MONOTONIC stamps to Unix time with one pair of readings taken at start, so every
/// time in a log shares one epoch (real dates in Foxglove, never 1970 mixed with today).
#[derive(Debug, Clone, Copy)]
pub struct EpochMap {
    mono0_ns: u64,
    real0_ns: u64,
}

impl EpochMap {
    /// Take the reference pair now.
    pub fn now() -> Self {
        Self { mono0_ns: monotonic_ns(), real0_ns: realtime_ns() }
    }
    /// A reference pair taken elsewhere: launch takes one and hands it to the logger and the Zenoh
    /// bridge (`--epoch`), so the local and the remote file stamp the run on one epoch.
    pub fn from_refs(monotonic_ref_ns: u64, unix_ref_ns: u64) -> Self {
        Self { mono0_ns: monotonic_ref_ns, real0_ns: unix_ref_ns }
    }
    /// The CLOCK_MONOTONIC half of the reference pair [ns].
    pub fn monotonic_ref_ns(&self) -> u64 {
        self.mono0_ns
    }
    /// The Unix (CLOCK_REALTIME) half of the reference pair [ns].
    pub fn unix_ref_ns(&self) -> u64 {
        self.real0_ns
    }
    /// Unix time [ns] of a CLOCK_MONOTONIC stamp.
    pub fn to_unix_ns(&self, mono_ns: u64) -> u64 {
        (self.real0_ns as i128 + mono_ns as i128 - self.mono0_ns as i128).max(0) as u64
    }
}

/// `MONO_NS:UNIX_NS`, as `--epoch` takes it.
impl std::fmt::Display for EpochMap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.mono0_ns, self.real0_ns)
    }
}

impl std::str::FromStr for EpochMap {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("{s:?} is not MONO_NS:UNIX_NS (two integers, e.g. 12345:1765000000000000000)");
        let (m, u) = s.split_once(':').ok_or_else(bad)?;
        Ok(Self::from_refs(m.parse().map_err(|_| bad())?, u.parse().map_err(|_| bad())?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_epoch_round_trips_through_its_text() {
        let e = EpochMap::from_refs(12_345, 1_765_000_000_000_000_000);
        let back: EpochMap = e.to_string().parse().unwrap();
        assert_eq!((back.monotonic_ref_ns(), back.unix_ref_ns()), (12_345, 1_765_000_000_000_000_000));
        assert_eq!(back.to_unix_ns(12_346), 1_765_000_000_000_000_001);
        assert!("12345".parse::<EpochMap>().is_err());
        assert!("-1:5".parse::<EpochMap>().is_err());
    }

    #[test]
    fn absolute_sleep_never_returns_early() {
        let t0 = monotonic_ns();
        let deadline = t0 + 2_000_000;
        sleep_until_ns(deadline);
        assert!(monotonic_ns() >= deadline);
        // A deadline in the past returns immediately (well under the 2 ms slept above).
        let t1 = monotonic_ns();
        sleep_until_ns(t0);
        assert!(monotonic_ns() - t1 < 2_000_000);
    }

    #[test]
    fn epoch_map_gives_todays_date() {
        let m = EpochMap::now();
        let unix = m.to_unix_ns(monotonic_ns());
        assert!(unix > 1_700_000_000 * NS_PER_S, "{unix}");
    }
}
