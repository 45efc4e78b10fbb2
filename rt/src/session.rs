//! Real-time set-up: memory locking and a CPU latency (PM QoS) request for the process; CPU
//! pinning, SCHED_FIFO and timer slack for the loop thread.
//!
//! Why a report instead of an error: a developer machine or a CI container may refuse any of
//! these (no CAP_SYS_NICE, a memlock ulimit, a CPU outside the affinity mask, no access to
//! `/dev/cpu_dma_latency`). The stack still runs, but its timing figures then mean something
//! else, so each refusal is printed loudly on stderr by the caller and written into the run's
//! report — never silently ignored.
//!
//! Why a PM QoS request: an idle CPU enters an idle state (C-state; on a KVM guest the
//! `haltpoll` driver halts the vCPU) whose exit latency is paid by the next timer wake-up. On the
//! 2-vCPU VM that doubles the loop's wake-up p50 and triples its p99 (docs/REALTIME.md,
//! BENCHMARKS.md). cyclictest, and every real-time guide, hold a request on
//! `/dev/cpu_dma_latency` for the whole run; so do the stack's real-time processes. The request is
//! **system-wide** (the kernel's CPU latency QoS), not per CPU: it is the one interface the kernel
//! withdraws by itself when the holder's descriptor closes, so a crashed process cannot leave the
//! machine polling; the per-CPU `power/pm_qos_resume_latency_us` is a shared sysfs value that
//! nobody restores after a crash. The cost is that no CPU enters a deep idle state while a run
//! lasts (more power, warmer cores), which is what cyclictest does too.

use std::fmt;
use std::fs::File;
use std::io::{Read, Write};
use std::path::Path;

pub use flexjoint_common::report::CpuLatencyState;
use flexjoint_common::report::RtSettings;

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
    /// The CPU latency (PM QoS) request.
    pub cpu_latency: CpuLatencyState,
    /// Human-readable refusals, one per setting that was refused.
    pub refusals: Vec<String>,
}

impl RtReport {
    /// True if everything asked for was granted.
    pub fn all_granted(&self) -> bool {
        self.refusals.is_empty()
    }

    /// The settings as the process reports carry them.
    pub fn settings(&self) -> RtSettings {
        RtSettings {
            rt: self.to_string(),
            fifo: self.fifo,
            pinned: self.pinned,
            memory_locked: self.locked,
            cpu_latency: self.cpu_latency,
            rt_refusals: self.refusals.clone(),
        }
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
        let qos = match (self.cpu_latency.requested_us, self.cpu_latency.held) {
            (Some(us), true) => match self.cpu_latency.effective_us {
                Some(e) => format!("CPU latency QoS {us} us held (system-wide, effective {e} us)"),
                None => format!("CPU latency QoS {us} us held (system-wide)"),
            },
            (Some(us), false) => format!("CPU latency QoS NOT held ({us} us refused)"),
            (None, _) => "CPU latency QoS left alone (as configured)".to_owned(),
        };
        write!(f, "{policy}, {cpu}, {lock}, {qos}")
    }
}

/// The kernel's system-wide CPU latency QoS device.
pub const CPU_DMA_LATENCY: &str = "/dev/cpu_dma_latency";

/// A held CPU latency request: the kernel keeps it while this descriptor is open and withdraws it
/// when it closes (drop, exit or crash).
#[derive(Debug)]
pub struct CpuLatencyRequest {
    _file: File,
}

/// Ask that no CPU enter an idle state with an exit latency above `us` (0 = none), through the
/// PM QoS device at `path` (production: [`CPU_DMA_LATENCY`]); the returned guard holds it.
pub fn hold_cpu_latency(path: &Path, us: u32, report: &mut RtReport) -> Option<CpuLatencyRequest> {
    report.cpu_latency.requested_us = Some(us);
    let opened = std::fs::OpenOptions::new().read(true).write(true).open(path).or_else(|e| {
        // Write access is what matters; a node readable only by its owner still takes a request.
        std::fs::OpenOptions::new().write(true).open(path).map_err(|_| e)
    });
    // The device takes the limit as a 4-byte native-endian integer.
    let written = opened.and_then(|mut f| f.write_all(&(us as i32).to_ne_bytes()).map(|()| f));
    match written {
        Ok(mut f) => {
            report.cpu_latency.held = true;
            let mut buf = [0u8; 4];
            report.cpu_latency.effective_us = f.read_exact(&mut buf).ok().map(|()| i32::from_ne_bytes(buf));
            Some(CpuLatencyRequest { _file: f })
        }
        Err(e) => {
            report.refusals.push(format!(
                "CPU latency QoS request ({us} us on {}) refused: {e} (needs root, or write access to it); idle CPUs \
                 will wake slowly",
                path.display()
            ));
            None
        }
    }
}

/// The real-time settings of one process, applied in the order that matters and reported once:
/// [`RtSession::start`] (memory lock and CPU latency request, before the ports are created, so
/// their shared memory is locked too), then [`RtSession::enter_loop`] on the loop thread. Holds
/// the PM QoS request for as long as it lives.
#[derive(Debug, Default)]
pub struct RtSession {
    report: RtReport,
    _cpu_latency: Option<CpuLatencyRequest>,
}

impl RtSession {
    /// No real-time settings (lockstep runs).
    pub fn none() -> Self {
        Self::default()
    }

    /// The process-wide part: `mlockall` if `lock_memory`, and the CPU latency request if
    /// `cpu_latency_us` is set.
    pub fn start(lock_memory: bool, cpu_latency_us: Option<u32>) -> Self {
        let mut s = Self::default();
        if lock_memory {
            lock_memory_now(&mut s.report);
        }
        if let Some(us) = cpu_latency_us {
            s._cpu_latency = hold_cpu_latency(Path::new(CPU_DMA_LATENCY), us, &mut s.report);
        }
        s
    }

    /// The loop thread's part, called on that thread: pin it to `cpu`, SCHED_FIFO at `priority`
    /// (None = normal scheduling, with 1 ns timer slack instead of the default 50 us), prefault
    /// the stack.
    pub fn enter_loop(&mut self, cpu: usize, priority: Option<u8>) {
        pin_current_thread(cpu, &mut self.report);
        if let Some(p) = priority {
            set_fifo_priority(p, &mut self.report);
        }
        if !self.report.fifo {
            set_min_timer_slack(); // SCHED_FIFO ignores slack; a normal (or refused) thread needs it
        }
        prefault_stack(256 * 1024);
    }

    /// What was asked for and granted.
    pub fn report(&self) -> &RtReport {
        &self.report
    }
}

/// Timer slack of the calling thread to 1 ns: a SCHED_OTHER thread's absolute sleeps otherwise
/// end up to 50 us late by design.
fn set_min_timer_slack() {
    // SAFETY: prctl(PR_SET_TIMERSLACK) takes a plain integer and has no memory effects.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
}

/// Lock all current and future memory of the process.
fn lock_memory_now(report: &mut RtReport) {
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
    fn cpu_latency_request_refused_on_a_read_only_node_is_reported() {
        let dir = std::env::temp_dir().join(format!("fj-pmqos-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A directory cannot be opened for writing, by root either.
        let mut r = RtReport::default();
        assert!(hold_cpu_latency(&dir, 0, &mut r).is_none());
        assert_eq!(r.cpu_latency.requested_us, Some(0));
        assert!(!r.cpu_latency.held);
        assert_eq!(r.refusals.len(), 1, "{:?}", r.refusals);
        assert!(r.refusals[0].contains("CPU latency QoS") && r.refusals[0].contains(&dir.display().to_string()));
        assert!(r.to_string().contains("CPU latency QoS NOT held (0 us refused)"), "{r}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn cpu_latency_request_writes_the_limit_as_a_native_i32() {
        let file = std::env::temp_dir().join(format!("fj-pmqos-{}.bin", std::process::id()));
        std::fs::write(&file, []).unwrap();
        let mut r = RtReport::default();
        let guard = hold_cpu_latency(&file, 25, &mut r);
        assert!(guard.is_some() && r.cpu_latency.held && r.refusals.is_empty());
        assert_eq!(std::fs::read(&file).unwrap(), 25i32.to_ne_bytes());
        assert!(r.to_string().contains("CPU latency QoS 25 us held"), "{r}");
        std::fs::remove_file(&file).unwrap();
    }

    #[test]
    fn left_alone_when_not_requested() {
        let s = RtSession::start(false, None);
        assert!(s.report().refusals.is_empty());
        assert!(s.report().to_string().contains("CPU latency QoS left alone (as configured)"));
    }

    #[test]
    fn prefault_runs() {
        prefault_stack(64 * 1024);
    }
}
