//! What the host did with each CPU during a run: the share of its time stolen by the hypervisor
//! and the share it sat idle, from the kernel's per-CPU counters in `/proc/stat`, read before and
//! after the run.
//!
//! Why: a run whose loop missed periods on a VM is either the loop's fault (an overrun, a bad
//! period) or the host's (the hypervisor gave the vCPU to a neighbour). The controller cannot see
//! the second from inside its loop — a stolen millisecond looks like a late wake-up — but the
//! kernel counts it, per CPU, as `steal`. So the controller reads the counters before its loop and
//! after it (never inside), and the verdict (`crate::verdict`) can say "the host stole 31 % of
//! CPU 1" instead of "the loop was late".

use serde::{Deserialize, Serialize};

/// The kernel's per-CPU counters.
pub const PROC_STAT: &str = "/proc/stat";

/// One CPU's cumulative times, in the kernel's ticks (USER_HZ).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CpuTimes {
    /// CPU number (`cpuN`).
    pub cpu: usize,
    /// Idle and waiting for I/O.
    pub idle: u64,
    /// Stolen by the hypervisor (time the vCPU wanted to run and was not run).
    pub steal: u64,
    /// Every state counted: user, nice, system, idle, iowait, irq, softirq, steal (guest time is
    /// already in user and nice).
    pub total: u64,
}

/// Each CPU's counters from the text of `/proc/stat` (the `cpuN` lines; the `cpu` total line and
/// everything else skipped; a line that does not parse is skipped).
pub fn parse(text: &str) -> Vec<CpuTimes> {
    text.lines()
        .filter_map(|line| {
            let mut f = line.split_whitespace();
            let cpu: usize = f.next()?.strip_prefix("cpu")?.parse().ok()?;
            let v: Vec<u64> = f.take(8).map(str::parse).collect::<Result<_, _>>().ok()?;
            // user nice system idle iowait irq softirq steal (older kernels: fewer columns).
            let at = |i: usize| v.get(i).copied().unwrap_or(0);
            (v.len() >= 4).then(|| CpuTimes { cpu, idle: at(3) + at(4), steal: at(7), total: v.iter().sum() })
        })
        .collect()
}

/// Each CPU's counters now (empty if `/proc/stat` cannot be read).
pub fn now() -> Vec<CpuTimes> {
    std::fs::read_to_string(PROC_STAT).map(|t| parse(&t)).unwrap_or_default()
}

/// How one CPU's time was spent between two readings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CpuShare {
    /// CPU number.
    pub cpu: usize,
    /// Stolen by the hypervisor [% of the interval].
    pub steal_pct: f64,
    /// Idle [% of the interval].
    pub idle_pct: f64,
}

/// The shares of each CPU present in both readings (a CPU whose counters did not advance is left
/// out: no time to share).
pub fn shares(before: &[CpuTimes], after: &[CpuTimes]) -> Vec<CpuShare> {
    after
        .iter()
        .filter_map(|a| {
            let b = before.iter().find(|b| b.cpu == a.cpu)?;
            let total = a.total.checked_sub(b.total).filter(|&t| t > 0)? as f64;
            let pct = |x: u64, y: u64| 100.0 * x.saturating_sub(y) as f64 / total;
            Some(CpuShare { cpu: a.cpu, steal_pct: pct(a.steal, b.steal), idle_pct: pct(a.idle, b.idle) })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two readings of a two-vCPU guest as the kernel prints them, 10 s (1000 ticks per CPU)
    /// apart: CPU 0 idle 70 % and stolen 5 %, CPU 1 stolen 31 % and idle 0 %.
    const BEFORE: &str = "cpu  200 0 100 5000 10 0 5 50 0 0
cpu0 100 0 50 2500 5 0 2 25 0 0
cpu1 100 0 50 2500 5 0 3 25 0 0
intr 12345 0 0
ctxt 999
";
    const AFTER: &str = "cpu  1040 0 300 5700 10 0 5 410 0 0
cpu0 250 0 150 3200 5 0 2 75 0 0
cpu1 790 0 50 2500 5 0 3 335 0 0
intr 22345 0 0
";

    #[test]
    fn the_stolen_and_idle_shares_of_each_cpu_come_from_two_readings_of_proc_stat() {
        let (b, a) = (parse(BEFORE), parse(AFTER));
        assert_eq!(b.len(), 2, "the total line and the others are skipped");
        assert_eq!(b[1], CpuTimes { cpu: 1, idle: 2505, steal: 25, total: 2683 });
        let s = shares(&b, &a);
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].cpu, s[0].steal_pct, s[0].idle_pct), (0, 5.0, 70.0));
        assert_eq!((s[1].cpu, s[1].steal_pct, s[1].idle_pct), (1, 31.0, 0.0));
    }

    #[test]
    fn a_cpu_missing_from_a_reading_or_without_time_is_left_out() {
        let b = parse(BEFORE);
        assert!(shares(&b, &b).is_empty(), "no tick passed");
        assert!(shares(&b[..1], &parse(AFTER)).iter().all(|s| s.cpu == 0));
        assert!(parse("cpu0 garbage\ncpuX 1 2 3 4\n").is_empty());
    }

    #[test]
    fn this_hosts_counters_are_read() {
        let now = now();
        assert!(!now.is_empty(), "/proc/stat names no CPU");
        assert!(now.iter().all(|c| c.total >= c.idle + c.steal));
    }
}
