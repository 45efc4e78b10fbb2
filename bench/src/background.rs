//! Optional background threads for `bench compare` (issue 8's VM knobs), off by default:
//!
//! - [`Background::keep_awake`]: a `SCHED_IDLE` thread spinning on the controller's CPU. It runs
//!   only when nothing else wants that CPU, so it never delays the controller (SCHED_FIFO preempts
//!   it at once), but the vCPU then never halts: the controller's wake-up skips the halt exit and
//!   the wake-up IPI through the hypervisor, which is most of a VM's wake-up latency. It costs a
//!   whole CPU of power; on bare metal, disabling deep C-states does the same.
//! - [`Background::memory_load`]: a normal-priority thread on another CPU streaming over a
//!   64 MiB buffer (reads and writes): shared-cache and memory-bandwidth pressure, to show how
//!   the loop behaves next to a busy neighbour.
//!
//! Both stop when the [`Background`] is dropped.

use flexjoint_rt::session::{self as rt, RtReport};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

/// A running background thread; stopped and joined on drop.
#[derive(Debug)]
pub struct Background {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
    /// What the thread obtained and was refused (pinning, SCHED_IDLE).
    pub rt: RtReport,
}

impl Background {
    fn spawn(cpu: usize, idle: bool, work: impl FnMut(&AtomicBool) + Send + 'static) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = std::sync::mpsc::channel();
        let flag = stop.clone();
        let mut work = work;
        let handle = std::thread::spawn(move || {
            let mut report = RtReport::default();
            rt::pin_current_thread(cpu, &mut report);
            if idle {
                let param = libc::sched_param { sched_priority: 0 };
                // SAFETY: plain syscall on the calling thread with a valid parameter.
                if unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } != 0 {
                    report.refusals.push(format!("SCHED_IDLE refused: {}", std::io::Error::last_os_error()));
                }
            }
            let _ = tx.send(report);
            work(&flag);
        });
        let rt = rx.recv().unwrap_or_default();
        Self { stop, handle: Some(handle), rt }
    }

    /// Spin under SCHED_IDLE on `cpu` (see the module docs).
    pub fn keep_awake(cpu: usize) -> Self {
        Self::spawn(cpu, true, |stop| {
            while !stop.load(Ordering::Relaxed) {
                std::hint::spin_loop();
            }
        })
    }

    /// Stream over 64 MiB on `cpu` at normal priority (see the module docs).
    pub fn memory_load(cpu: usize) -> Self {
        Self::spawn(cpu, false, |stop| {
            let mut buf = vec![1u64; 8 << 20];
            let mut x = 1u64;
            while !stop.load(Ordering::Relaxed) {
                for v in buf.iter_mut() {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(*v);
                    *v = x;
                }
            }
            std::hint::black_box(&buf);
        })
    }
}

impl Drop for Background {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
