//! Real-time set-up of a thread: memory locking, CPU pinning, SCHED_FIFO.
//!
//! Why a report instead of an error: a developer machine or a CI container may refuse any of
//! these (no CAP_SYS_NICE, a memlock ulimit, a CPU outside the affinity mask). The stack still
//! runs, but its timing figures then mean something else, so each refusal is printed loudly on
//! stderr by the caller and written into the run's report — never silently ignored.

use std::fmt;

/// What was asked for and what the OS granted.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RtReport {
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` asked for.
    pub lock_requested: bool,
    /// `mlockall` succeeded.
    pub locked: bool,
    /// CPU asked for.
    pub cpu_requested: Option<usize>,
    /// Pinning to it succeeded.
    pub pinned: bool,
    /// SCHED_FIFO priority asked for (None = normal scheduling asked).
    pub priority_requested: Option<u8>,
    /// SCHED_FIFO obtained.
    pub fifo: bool,
    /// Human-readable refusals, one per setting that was refused.
    pub refusals: Vec<String>,
}

impl RtReport {
    /// True if everything asked for was granted.
    pub fn all_granted(&self) -> bool {
        self.refusals.is_empty()
    }
}

impl fmt::Display for RtReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let policy = match (self.priority_requested, self.fifo) {
            (Some(p), true) => format!("SCHED_FIFO {p}"),
            (Some(p), false) => format!("SCHED_OTHER (SCHED_FIFO {p} REFUSED)"),
            (None, _) => "SCHED_OTHER (as configured)".to_owned(),
        };
        let cpu = match (self.cpu_requested, self.pinned) {
            (Some(c), true) => format!("pinned to CPU {c}"),
            (Some(c), false) => format!("NOT pinned (CPU {c} refused)"),
            (None, _) => "not pinned".to_owned(),
        };
        let lock = match (self.lock_requested, self.locked) {
            (true, true) => "memory locked",
            (true, false) => "memory NOT locked (mlockall refused)",
            (false, _) => "memory not locked (as configured)",
        };
        write!(f, "{policy}, {cpu}, {lock}")
    }
}

/// Lock all current and future memory of the process.
pub fn lock_memory(report: &mut RtReport) {
    report.lock_requested = true;
    // SAFETY: mlockall has no memory-safety preconditions.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        report.locked = true;
    } else {
        let err = std::io::Error::last_os_error();
        report.refusals.push(format!("mlockall refused: {err} (needs CAP_IPC_LOCK or `ulimit -l unlimited`)"));
    }
}

/// Pin the calling thread to `cpu`.
pub fn pin_current_thread(cpu: usize, report: &mut RtReport) {
    report.cpu_requested = Some(cpu);
    // core_affinity panics on a CPU index beyond the kernel's cpu_set_t: ask only for CPUs the
    // process may run on.
    let allowed = core_affinity::get_core_ids().unwrap_or_default().iter().any(|c| c.id == cpu);
    if allowed && core_affinity::set_for_current(core_affinity::CoreId { id: cpu }) {
        report.pinned = true;
    } else {
        report.refusals.push(format!("pinning to CPU {cpu} refused (not in this process's affinity mask?)"));
    }
}

/// Put the calling thread under SCHED_FIFO at `priority` (1..=99).
pub fn set_fifo_priority(priority: u8, report: &mut RtReport) {
    use thread_priority::*;
    report.priority_requested = Some(priority);
    let result = ThreadPriorityValue::try_from(priority).map_err(|e| format!("{e:?}")).and_then(|value| {
        set_thread_priority_and_policy(
            thread_native_id(),
            ThreadPriority::Crossplatform(value),
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        )
        .map_err(|e| format!("{e:?}"))
    });
    match result {
        Ok(()) => report.fifo = true,
        Err(e) => report
            .refusals
            .push(format!("SCHED_FIFO priority {priority} refused: {e} (needs CAP_SYS_NICE or an rtprio limit)")),
    }
}

/// Touch `bytes` of stack so the pages are faulted in (and locked) before the loop starts.
#[inline(never)]
pub fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 4096;
    fn touch(left: usize) -> u8 {
        let mut buf = [0u8; CHUNK];
        // SAFETY: volatile write to a local buffer.
        unsafe { core::ptr::write_volatile(&mut buf[0], left as u8) };
        let r = if left > CHUNK { touch(left - CHUNK) } else { 0 };
        // SAFETY: volatile read of the same local buffer.
        r ^ unsafe { core::ptr::read_volatile(&buf[0]) }
    }
    std::hint::black_box(touch(bytes));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusal_is_reported_not_hidden() {
        let mut r = RtReport::default();
        pin_current_thread(100_000, &mut r); // no such CPU
        assert!(!r.pinned);
        assert_eq!(r.refusals.len(), 1);
        assert!(r.to_string().contains("NOT pinned"), "{r}");
    }

    #[test]
    fn prefault_runs() {
        prefault_stack(64 * 1024);
    }
}
