//! `[timing]` and `[realtime]`: when the loops run, and where and how they are scheduled.
//!
//! Why together: both are about the real-time schedule, not the physics. `[timing]` gives the
//! control period every other section's time bounds are counted in; `[realtime]` the CPUs,
//! SCHED_FIFO priorities, memory locking and CPU latency request of the real-time processes.

use super::ConfigError;
use super::check::{CPU_SETSIZE, cpu, invalid, range};
use serde::{Deserialize, Serialize};

/// The control period and phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimingParams {
    /// Control period [s] (1 kHz in the paper's setting: 0.001).
    pub period_s: f64,
    /// In real-time mode the controller wakes this long after each sensor tick [s].
    pub controller_phase_offset_s: f64,
    /// If the sample of this tick is not there at the wake-up (the plant is late), the controller
    /// polls for it this much longer before it skips the cycle [s].
    pub sensor_wait_s: f64,
}

impl Default for TimingParams {
    fn default() -> Self {
        Self { period_s: 0.001, controller_phase_offset_s: 0.000125, sensor_wait_s: 0.0003 }
    }
}

impl TimingParams {
    /// Every value of `[timing]`: a period of 1e-5 ..= 0.1 s, the controller's phase offset and
    /// sensor wait together within 0.9 period.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        range("timing.period_s", self.period_s, 1e-5, 0.1, "1e-5 ..= 0.1 s")?;
        range(
            "timing.controller_phase_offset_s",
            self.controller_phase_offset_s,
            0.0,
            self.period_s * 0.9,
            &format!("0 ..= 0.9 period = {} s", self.period_s * 0.9),
        )?;
        range(
            "timing.sensor_wait_s",
            self.sensor_wait_s,
            0.0,
            self.period_s * 0.9 - self.controller_phase_offset_s,
            &format!(
                "0 ..= 0.9 period - controller_phase_offset_s = {} s",
                self.period_s * 0.9 - self.controller_phase_offset_s
            ),
        )
    }
}

/// CPU placement, scheduling and memory locking of the processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeParams {
    /// CPU the controller's 1 kHz thread is pinned to.
    pub controller_cpu: usize,
    /// SCHED_FIFO priority of the controller thread, 1..=99.
    pub controller_priority: u8,
    /// CPU of the plant simulator.
    pub plant_cpu: usize,
    /// SCHED_FIFO priority of the plant simulator, 1..=99; 0 = normal scheduling.
    pub plant_priority: u8,
    /// CPU of the logger (runs at normal priority).
    pub logger_cpu: usize,
    /// Lock all memory of the real-time processes (mlockall) before their loops start.
    pub lock_memory: bool,
    /// CPU latency (PM QoS) limit the real-time processes hold on `/dev/cpu_dma_latency` for the
    /// whole run [us]: idle CPUs then never enter a state slower to leave (0 = poll, never halt;
    /// what cyclictest holds). -1 = leave the machine's idle policy alone.
    pub cpu_dma_latency_us: i64,
}

impl RealtimeParams {
    /// The CPU latency request to hold [us], or None to leave the idle policy alone.
    pub fn cpu_latency_request_us(&self) -> Option<u32> {
        u32::try_from(self.cpu_dma_latency_us).ok()
    }

    /// Every value of `[realtime]` that holds on any machine: CPUs an affinity mask can name,
    /// SCHED_FIFO priorities, a latency request the kernel takes.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        // Portable: a config recorded on another machine must still load (simulate, report);
        // whether these CPUs exist here is `check_host`'s question, when the stack starts.
        cpu("realtime.controller_cpu", self.controller_cpu, CPU_SETSIZE)?;
        cpu("realtime.plant_cpu", self.plant_cpu, CPU_SETSIZE)?;
        cpu("realtime.logger_cpu", self.logger_cpu, CPU_SETSIZE)?;
        if !(1..=99).contains(&self.controller_priority) {
            return Err(invalid("realtime.controller_priority", self.controller_priority, "1 ..= 99 (SCHED_FIFO)"));
        }
        if self.plant_priority > 99 {
            return Err(invalid("realtime.plant_priority", self.plant_priority, "0 (normal) or 1 ..= 99 (SCHED_FIFO)"));
        }
        // The kernel's limit is an s32 of microseconds (2000 s is already "no limit" in practice).
        if !(self.cpu_dma_latency_us == -1 || (0..=2_000_000_000).contains(&self.cpu_dma_latency_us)) {
            return Err(invalid(
                "realtime.cpu_dma_latency_us",
                self.cpu_dma_latency_us,
                "0 ..= 2000000000 us, or -1 (leave the idle policy alone)",
            ));
        }
        Ok(())
    }
}

impl Default for RealtimeParams {
    fn default() -> Self {
        Self {
            controller_cpu: 1,
            controller_priority: 80,
            plant_cpu: 0,
            plant_priority: 70,
            logger_cpu: 0,
            lock_memory: true,
            cpu_dma_latency_us: 0,
        }
    }
}
