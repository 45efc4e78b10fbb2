//! Termination requests (SIGINT, SIGTERM, SIGHUP) as a flag the loops poll.
//!
//! Why our own handler: iceoryx2's default signal handling installs handlers lazily at the first
//! `wait` and then swallows Ctrl-C; every flexjoint node is created with signal handling disabled
//! and the process owns its signals. The handler only stores to an atomic (async-signal-safe);
//! loops check [`termination_requested`] once per cycle (one relaxed load, no syscall).

use std::sync::atomic::{AtomicI32, Ordering};

static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    SIGNAL.store(sig, Ordering::Relaxed);
}

/// Install the handler for SIGINT, SIGTERM and SIGHUP. Interrupted sleeps are resumed by the
/// callers (`SA_RESTART` is not relied upon).
pub fn install_termination_handler() {
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: a zeroed sigaction with a valid handler and an empty mask is well-formed; the
        // handler is async-signal-safe (one atomic store).
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as *const () as libc::sighandler_t;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
}

/// The signal that asked this process to stop, if any.
#[inline]
pub fn termination_requested() -> Option<i32> {
    match SIGNAL.load(Ordering::Relaxed) {
        0 => None,
        s => Some(s),
    }
}

/// Ask this process to stop, as a signal would (used by end-of-scenario and peer shutdown paths).
pub fn request_termination(sig: i32) {
    SIGNAL.store(sig, Ordering::Relaxed);
}
