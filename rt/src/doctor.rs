//! `flexjoint doctor`: the host a real joint will run on, checked the way a real-time engineer
//! checks it before trusting a latency figure.
//!
//! Why: a 1 kHz loop's worst case is set less by its own code than by the host under it — a kernel
//! that cannot preempt, a CPU shared with other tasks and interrupts, a governor that ramps the
//! clock, deep idle states, a hypervisor that takes the vCPU away. The stack asks for what it can
//! (SCHED_FIFO, pinning, `mlockall`, a PM QoS request) and says when it is refused; what only the
//! administrator can change is checked here, each finding with what it means for the loop and the
//! command that changes it. Everything is read from `/proc` and `/sys` under a root directory
//! (`/` on a real host, a fake tree in the tests) and from the process's own limits.

use serde::Serialize;
use std::path::PathBuf;

/// How a finding bears on the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
pub enum Status {
    /// Nothing to do.
    #[serde(rename = "ok")]
    Ok,
    /// Worth knowing; does not by itself hurt the loop.
    #[serde(rename = "note")]
    Note,
    /// Would hurt the loop's worst case: `doctor` exits 1.
    #[serde(rename = "hurts")]
    Hurts,
}

impl Status {
    fn tag(self) -> &'static str {
        match self {
            Self::Ok => "[ ok  ]",
            Self::Note => "[note ]",
            Self::Hurts => "[HURTS]",
        }
    }
}

/// One check.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Finding {
    /// What is checked (`kernel preemption`, `isolated CPU`, ...).
    pub check: &'static str,
    /// The verdict.
    pub status: Status,
    /// What was found.
    pub found: String,
    /// What it means for the loop.
    pub meaning: String,
    /// The command or setting that changes it (None when nothing is to be done).
    pub fix: Option<String>,
}

/// The process's own limits, as `getrlimit` and `geteuid` give them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Effective uid 0: no limit below applies.
    pub root: bool,
    /// RLIMIT_MEMLOCK [bytes] (None: unlimited).
    pub memlock_bytes: Option<u64>,
    /// RLIMIT_RTPRIO.
    pub rtprio: u64,
}

impl Limits {
    /// This process's.
    pub fn of_this_process() -> Self {
        let get = |r| {
            // SAFETY: getrlimit writes one rlimit struct.
            let mut l = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
            unsafe { libc::getrlimit(r, &mut l) };
            l.rlim_cur
        };
        let memlock = get(libc::RLIMIT_MEMLOCK);
        // SAFETY: geteuid has no preconditions.
        let root = unsafe { libc::geteuid() } == 0;
        Self {
            root,
            memlock_bytes: (memlock != libc::RLIM_INFINITY).then_some(memlock),
            rtprio: get(libc::RLIMIT_RTPRIO),
        }
    }
}

/// What the loop needs of the host: the CPU it runs on and its SCHED_FIFO priority.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopNeeds {
    /// `realtime.controller_cpu`.
    pub cpu: usize,
    /// `realtime.controller_priority`.
    pub priority: u64,
}

/// Idle states whose exit latency is above this [us] are named (a wake-up from one costs the loop
/// that much).
pub const DEEP_IDLE_US: u64 = 10;

/// A `/proc` and `/sys` tree to read: `/` or a fake one.
#[derive(Debug, Clone)]
pub struct HostTree {
    root: PathBuf,
}

impl HostTree {
    /// The tree under `root` (`/` for this host).
    pub fn at(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    fn path(&self, p: &str) -> PathBuf {
        self.root.join(p.trim_start_matches('/'))
    }

    fn read(&self, p: &str) -> Option<String> {
        std::fs::read_to_string(self.path(p)).ok().map(|s| s.trim().to_owned())
    }

    fn entries(&self, p: &str) -> Vec<(String, PathBuf)> {
        let mut v: Vec<(String, PathBuf)> = std::fs::read_dir(self.path(p))
            .map(|d| d.flatten().map(|e| (e.file_name().to_string_lossy().into_owned(), e.path())).collect())
            .unwrap_or_default();
        v.sort();
        v
    }
}

/// A CPU list as the kernel prints it (`0-2,5`); None for text that is not one.
pub fn parse_cpu_list(text: &str) -> Option<Vec<usize>> {
    let mut cpus = Vec::new();
    for part in text.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => cpus.extend(a.trim().parse::<usize>().ok()?..=b.trim().parse::<usize>().ok()?),
            None => cpus.push(part.trim().parse().ok()?),
        }
    }
    Some(cpus)
}

fn finding(check: &'static str, status: Status, found: String, meaning: &str, fix: Option<&str>) -> Finding {
    Finding { check, status, found, meaning: meaning.to_owned(), fix: fix.map(str::to_owned) }
}

/// Every check, in the order an engineer walks them.
pub fn examine(t: &HostTree, need: LoopNeeds, lim: Limits) -> Vec<Finding> {
    use Status::{Hurts, Note, Ok};
    let cpu = need.cpu;
    let mut out = Vec::new();

    // Kernel preemption model.
    let version = t.read("/proc/sys/kernel/version").unwrap_or_default();
    let rt = t.read("/sys/kernel/realtime").as_deref() == Some("1") || version.contains("PREEMPT_RT");
    out.push(if rt {
        finding("kernel preemption", Ok, format!("PREEMPT_RT ({version})"), "the kernel can preempt almost anywhere: bounded wake-up latency", None)
    } else {
        let model = ["PREEMPT_DYNAMIC", "PREEMPT", "VOLUNTARY"].into_iter().find(|m| version.contains(m)).unwrap_or("no preemption");
        // A PREEMPT_DYNAMIC kernel runs one of its modes: the scheduler's debugfs file marks the
        // current one "(full)"; where it cannot be read, the boot's `preempt=` says it.
        let mode = (model == "PREEMPT_DYNAMIC")
            .then(|| {
                let debugfs = t.read("/sys/kernel/debug/sched/preempt").and_then(|s| {
                    let m = s.split_whitespace().find(|w| w.starts_with('(') && w.ends_with(')'))?;
                    Some((m.trim_matches(|c| c == '(' || c == ')').to_owned(), "sched/preempt"))
                });
                debugfs.or_else(|| {
                    let cmdline = t.read("/proc/cmdline")?;
                    let m = cmdline.split_whitespace().find_map(|w| w.strip_prefix("preempt="))?;
                    Some((m.to_owned(), "preempt= on the kernel command line"))
                })
            })
            .flatten();
        let (found, meaning) = match &mode {
            Some((m, from)) if m == "none" => (
                format!("{model} in mode none ({from}), not PREEMPT_RT ({version})"),
                "no kernel preemption at all: a woken real-time thread waits until the kernel work on its CPU returns to user space or yields (a peer's file writes, reclaim), worst cases of milliseconds",
            ),
            Some((m, from)) => (
                format!("{model} in mode {m} ({from}), not PREEMPT_RT ({version})"),
                "a non-RT kernel holds the loop's wake-up behind non-preemptible kernel sections: worst cases of hundreds of microseconds to milliseconds",
            ),
            None => (
                format!("{model}, not PREEMPT_RT ({version})"),
                "a non-RT kernel holds the loop's wake-up behind non-preemptible kernel sections: worst cases of hundreds of microseconds to milliseconds",
            ),
        };
        let fix = if mode.as_ref().is_some_and(|(m, _)| m != "full") {
            "boot a PREEMPT_RT kernel (e.g. Debian/Ubuntu linux-image-rt, or CONFIG_PREEMPT_RT=y); short of that, preempt=full on the kernel command line"
        } else {
            "boot a PREEMPT_RT kernel (e.g. Debian/Ubuntu linux-image-rt, or CONFIG_PREEMPT_RT=y)"
        };
        finding("kernel preemption", Hurts, found, meaning, Some(fix))
    });

    // The loop's CPU: isolated from the scheduler, without the tick.
    let listed = |p: &str| t.read(p).and_then(|s| parse_cpu_list(&s)).unwrap_or_default();
    let isolated = listed("/sys/devices/system/cpu/isolated");
    out.push(if isolated.contains(&cpu) {
        finding("isolated CPU", Ok, format!("CPU {cpu} is isolated ({isolated:?})"), "no other task is scheduled there unless pinned to it", None)
    } else {
        finding(
            "isolated CPU",
            Hurts,
            format!("CPU {cpu} is not isolated (isolated: {isolated:?})"),
            "the scheduler may run any task on the loop's CPU; its wake-up then waits for that task's time slice or preemption point",
            Some(&format!("kernel command line: isolcpus={cpu} (or a cpuset/cgroup partition for CPU {cpu})")),
        )
    });
    let nohz = listed("/sys/devices/system/cpu/nohz_full");
    out.push(if nohz.contains(&cpu) {
        finding(
            "tickless CPU",
            Ok,
            format!("CPU {cpu} is nohz_full"),
            "no periodic scheduler tick interrupts the loop",
            None,
        )
    } else {
        finding(
            "tickless CPU",
            Note,
            format!("CPU {cpu} is not nohz_full (nohz_full: {nohz:?})"),
            "the scheduler tick interrupts the CPU every 1-4 ms for a few microseconds",
            Some(&format!("kernel command line: nohz_full={cpu} rcu_nocbs={cpu}")),
        )
    });

    // Interrupts that may be served on the loop's CPU.
    let mut irqs = Vec::new();
    for (name, dir) in t.entries("/proc/irq") {
        if name.parse::<u32>().is_err() {
            continue;
        }
        let aff = std::fs::read_to_string(dir.join("smp_affinity_list")).ok().and_then(|s| parse_cpu_list(&s));
        if aff.is_some_and(|a| a.contains(&cpu)) {
            irqs.push(name);
        }
    }
    out.push(if irqs.is_empty() {
        finding("interrupts on the loop's CPU", Ok, format!("no device interrupt may be served on CPU {cpu}"), "the loop is not interrupted by devices", None)
    } else {
        let shown = irqs.iter().take(8).cloned().collect::<Vec<_>>().join(", ");
        finding(
            "interrupts on the loop's CPU",
            Hurts,
            format!("{} device interrupt(s) may be served on CPU {cpu} (IRQ {shown}{})", irqs.len(), if irqs.len() > 8 { ", ..." } else { "" }),
            "a device interrupt and its handler run ahead of the loop, however high its priority",
            Some(&format!("for each IRQ N: echo <the other CPUs> > /proc/irq/N/smp_affinity_list (and IRQBALANCE_BANNED_CPULIST={cpu} for irqbalance)")),
        )
    });

    // Frequency and idle states of the loop's CPU.
    let cpu_dir = format!("/sys/devices/system/cpu/cpu{cpu}");
    out.push(match t.read(&format!("{cpu_dir}/cpufreq/scaling_governor")) {
        None => finding("CPU frequency", Ok, format!("no cpufreq scaling on CPU {cpu} (fixed, or the hypervisor's)"), "the clock does not ramp under the loop", None),
        Some(g) if g == "performance" => finding("CPU frequency", Ok, "governor performance".to_owned(), "the clock stays at its highest", None),
        Some(g) => finding(
            "CPU frequency",
            Hurts,
            format!("governor {g} on CPU {cpu}"),
            "the clock ramps down while the loop idles between cycles; each cycle then runs slower and wakes into a frequency change",
            Some(&format!("cpupower -c {cpu} frequency-set -g performance")),
        ),
    });
    let mut deep = Vec::new();
    for (name, dir) in t.entries(&format!("{cpu_dir}/cpuidle")) {
        if !name.starts_with("state") {
            continue;
        }
        let read = |f: &str| std::fs::read_to_string(dir.join(f)).ok().map(|s| s.trim().to_owned());
        let latency: u64 = read("latency").and_then(|l| l.parse().ok()).unwrap_or(0);
        let disabled = read("disable").as_deref() == Some("1");
        if latency > DEEP_IDLE_US && !disabled {
            deep.push(format!("{} ({latency} us)", read("name").unwrap_or(name)));
        }
    }
    out.push(if deep.is_empty() {
        finding("idle states", Ok, format!("no enabled idle state of CPU {cpu} exits slower than {DEEP_IDLE_US} us"), "waking from idle costs the loop little", None)
    } else {
        finding(
            "idle states",
            Note,
            format!("CPU {cpu} may enter {}", deep.join(", ")),
            "a wake-up from a deep state adds its exit latency; the stack's CPU latency request (timing.cpu_dma_latency_us, held during a run) keeps the CPUs out of them while it runs",
            Some(&format!("cpupower -c {cpu} idle-set -D {DEEP_IDLE_US} (or leave it to the stack's PM QoS request)")),
        )
    });

    // Scheduler limits on real-time tasks.
    let runtime: Option<i64> = t.read("/proc/sys/kernel/sched_rt_runtime_us").and_then(|s| s.parse().ok());
    let period: Option<i64> = t.read("/proc/sys/kernel/sched_rt_period_us").and_then(|s| s.parse().ok());
    out.push(match (runtime, period) {
        (Some(r), Some(p)) if r >= 0 && r < p => finding(
            "RT throttling",
            Note,
            format!("real-time tasks may use {r} of every {p} us"),
            "harmless for a 1 kHz loop using a few percent of its CPU; a runaway real-time task is stopped for the rest of each period instead of hanging the CPU",
            Some("sysctl kernel.sched_rt_runtime_us=-1 (only once the loop is trusted)"),
        ),
        (Some(r), _) => finding("RT throttling", Ok, format!("sched_rt_runtime_us = {r}"), "real-time tasks are not throttled", None),
        _ => finding("RT throttling", Note, "sched_rt_runtime_us unreadable".to_owned(), "unknown", None),
    });
    let timer_migration = t.read("/proc/sys/kernel/timer_migration");
    out.push(if timer_migration.as_deref() == Some("1") {
        finding(
            "timer migration",
            Note,
            "timer_migration = 1".to_owned(),
            "other CPUs' timers may be moved to a busy CPU, the loop's among them",
            Some("sysctl kernel.timer_migration=0"),
        )
    } else {
        finding(
            "timer migration",
            Ok,
            format!("timer_migration = {}", timer_migration.unwrap_or_else(|| "absent".to_owned())),
            "timers stay where they were armed",
            None,
        )
    });

    // The process's own limits.
    out.push(match (lim.root, lim.memlock_bytes) {
        (true, _) | (false, None) => finding(
            "memory locking",
            Ok,
            if lim.root { "root: mlockall allowed".to_owned() } else { "RLIMIT_MEMLOCK unlimited".to_owned() },
            "the stack's pages stay in memory: no page fault in the loop",
            None,
        ),
        (false, Some(b)) => finding(
            "memory locking",
            Hurts,
            format!("RLIMIT_MEMLOCK {} KiB", b / 1024),
            "mlockall of the whole process fails: the loop can take a page fault (milliseconds from disk)",
            Some("limits.conf: <user> - memlock unlimited (or run with CAP_IPC_LOCK)"),
        ),
    });
    out.push(if lim.root || lim.rtprio >= need.priority {
        finding(
            "real-time priority",
            Ok,
            if lim.root { "root: SCHED_FIFO allowed".to_owned() } else { format!("RLIMIT_RTPRIO {}", lim.rtprio) },
            "the loop gets SCHED_FIFO at its configured priority",
            None,
        )
    } else {
        finding(
            "real-time priority",
            Hurts,
            format!("RLIMIT_RTPRIO {} < the loop's priority {}", lim.rtprio, need.priority),
            "SCHED_FIFO is refused: the loop runs as an ordinary task, behind every other",
            Some(&format!("limits.conf: <user> - rtprio {} (or run with CAP_SYS_NICE)", need.priority.max(99))),
        )
    });
    let swaps = t.read("/proc/swaps").map_or(0, |s| s.lines().skip(1).filter(|l| !l.trim().is_empty()).count());
    out.push(if swaps == 0 {
        finding("swap", Ok, "no swap".to_owned(), "no process stalls the machine paging", None)
    } else {
        finding(
            "swap",
            Note,
            format!("{swaps} swap area(s)"),
            "the stack locks its own memory; other processes paging still load the disk and the kernel",
            Some("swapoff -a on the robot's host"),
        )
    });

    // The kernel's memory monitor (DAMON): its thread works at normal priority, but in kernel
    // sections the loop's wake-up waits behind when it runs on the loop's CPU.
    let kdamonds = running_kdamonds(t);
    out.push(if kdamonds.is_empty() {
        finding("memory monitor (DAMON)", Ok, "no kdamond running".to_owned(), "no kernel thread samples and reclaims memory on its own schedule", None)
    } else {
        let on_loop_cpu: Vec<&Kdamond> = kdamonds.iter().filter(|k| k.cpus.as_ref().is_none_or(|c| c.contains(&cpu))).collect();
        let found = kdamonds.iter().map(|k| k.describe()).collect::<Vec<_>>().join("; ");
        if on_loop_cpu.is_empty() {
            finding(
                "memory monitor (DAMON)",
                Note,
                found,
                "kept off the loop's CPU: the loop is spared, the CPUs it may run on (the plant's, the logger's) are not",
                Some("echo off > /sys/kernel/mm/damon/admin/kdamonds/N/state (or the damon_reclaim / damon_lru_sort module's enabled=N)"),
            )
        } else {
            let pids = on_loop_cpu.iter().map(|k| k.pid.clone()).collect::<Vec<_>>().join(" ");
            finding(
                "memory monitor (DAMON)",
                Hurts,
                found,
                &format!(
                    "a kdamond may run on CPU {cpu}, and the loop's wake-up waits behind its kernel work: on a 2-vCPU VM, cyclictest's p99.9 was 245-487 us with it there, 75-108 us with it off or kept off that CPU (BENCHMARKS.md)"
                ),
                Some(&format!(
                    "keep it off CPU {cpu}: taskset -pc <the other CPUs> {pids}; or stop it: echo off > /sys/kernel/mm/damon/admin/kdamonds/N/state (damon_reclaim / damon_lru_sort: the module's enabled=N)"
                )),
            )
        }
    });

    // A hypervisor under the host.
    let vm = t
        .read("/proc/cpuinfo")
        .is_some_and(|c| c.lines().any(|l| l.starts_with("flags") && l.split_whitespace().any(|f| f == "hypervisor")));
    let steal = t
        .read("/proc/stat")
        .and_then(|s| flexjoint_common::cpu_time::parse(&s).into_iter().find(|c| c.cpu == cpu))
        .filter(|c| c.total > 0)
        .map(|c| 100.0 * c.steal as f64 / c.total as f64);
    let steal_text = steal.map_or(String::new(), |s| format!(", {s:.2} % of CPU {cpu}'s time stolen since boot"));
    out.push(if vm {
        finding(
            "hypervisor",
            Hurts,
            format!("a virtual machine (cpuinfo flag hypervisor){steal_text}"),
            "the hypervisor can take the vCPU away for milliseconds, whatever runs inside: its latency figures are the host's, not this kernel's",
            Some("run the joint on bare metal (or a vCPU pinned to a dedicated, isolated host core)"),
        )
    } else {
        finding("hypervisor", Ok, format!("bare metal{steal_text}"), "no hypervisor takes the CPU away", None)
    });
    out
}

/// One running DAMON thread: the sysfs interface's `kdamonds/N` or a module's (`damon_reclaim`,
/// `damon_lru_sort`).
struct Kdamond {
    /// `kdamond N` or the module's name.
    name: String,
    pid: String,
    /// What it monitors and does: `paddr, sampling every 500 ms, pageout`.
    what: String,
    /// The CPUs it may run on (`Cpus_allowed_list` of its `/proc/PID/status`); None if unreadable.
    cpus: Option<Vec<usize>>,
}

impl Kdamond {
    fn describe(&self) -> String {
        let cpus = self.cpus.as_ref().map_or("unknown CPUs".to_owned(), |c| format!("CPUs {c:?}"));
        format!("{} (pid {}) on{}, may run on {cpus}", self.name, self.pid, self.what)
    }
}

fn running_kdamonds(t: &HostTree) -> Vec<Kdamond> {
    let cpus_of = |pid: &str| {
        t.read(&format!("/proc/{pid}/status"))?
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .and_then(|l| parse_cpu_list(l.trim()))
    };
    let mut out = Vec::new();
    let admin = "/sys/kernel/mm/damon/admin/kdamonds";
    for (n, _) in t.entries(admin) {
        if n.parse::<u32>().is_err() || t.read(&format!("{admin}/{n}/state")).as_deref() != Some("on") {
            continue;
        }
        let pid = t.read(&format!("{admin}/{n}/pid")).unwrap_or_else(|| "?".to_owned());
        let mut what = String::new();
        for (c, _) in t.entries(&format!("{admin}/{n}/contexts")) {
            let ctx = format!("{admin}/{n}/contexts/{c}");
            if let Some(ops) = t.read(&format!("{ctx}/operations")) {
                what += &format!(" {ops}");
            }
            if let Some(us) =
                t.read(&format!("{ctx}/monitoring_attrs/intervals/sample_us")).and_then(|u| u.parse::<u64>().ok())
            {
                what += &format!(", sampling every {} ms", us as f64 / 1e3);
            }
            for (sch, _) in t.entries(&format!("{ctx}/schemes")) {
                if let Some(action) = t.read(&format!("{ctx}/schemes/{sch}/action")) {
                    what += &format!(", {action}");
                }
            }
        }
        let cpus = cpus_of(&pid);
        out.push(Kdamond { name: format!("kdamond {n}"), pid, what, cpus });
    }
    for module in ["damon_reclaim", "damon_lru_sort"] {
        let param = |f: &str| t.read(&format!("/sys/module/{module}/parameters/{f}"));
        if param("enabled").as_deref() == Some("Y") {
            let pid = param("kdamond_pid").unwrap_or_else(|| "?".to_owned());
            let cpus = cpus_of(&pid);
            out.push(Kdamond { name: module.to_owned(), pid, what: String::new(), cpus });
        }
    }
    out
}

/// Whether a check list lets a latency figure be trusted: no finding hurts the loop.
pub fn passes(findings: &[Finding]) -> bool {
    findings.iter().all(|f| f.status != Status::Hurts)
}

/// The findings for people: one block per check, the worst marked.
pub fn render(findings: &[Finding]) -> String {
    let mut s = String::new();
    for f in findings {
        s += &format!("{} {}: {}\n", f.status.tag(), f.check, f.found);
        if f.status != Status::Ok {
            s += &format!("        {}\n", f.meaning);
            if let Some(fix) = &f.fix {
                s += &format!("        fix: {fix}\n");
            }
        }
    }
    let hurts = findings.iter().filter(|f| f.status == Status::Hurts).count();
    s += &if hurts == 0 {
        "doctor: nothing on this host would hurt the loop\n".to_owned()
    } else {
        format!(
            "doctor: {hurts} finding(s) would hurt the loop: latency figures taken here are this host's, not the stack's best\n"
        )
    };
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fake `/proc` + `/sys` tree in a fresh directory.
    struct Tree(PathBuf);

    impl Tree {
        fn new(name: &str) -> Self {
            let d = std::env::temp_dir().join(format!("flexjoint-doctor-{}-{name}", std::process::id()));
            let _ = std::fs::remove_dir_all(&d);
            std::fs::create_dir_all(&d).unwrap();
            Self(d)
        }
        fn file(&self, p: &str, text: &str) -> &Self {
            let path = self.0.join(p.trim_start_matches('/'));
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(path, text).unwrap();
            self
        }
        fn host(&self) -> HostTree {
            HostTree::at(&self.0)
        }
    }

    impl Drop for Tree {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    const NEED: LoopNeeds = LoopNeeds { cpu: 1, priority: 80 };
    const USER_WITH_LIMITS: Limits = Limits { root: false, memlock_bytes: None, rtprio: 99 };

    fn status_of(f: &[Finding], check: &str) -> Status {
        f.iter().find(|x| x.check == check).unwrap_or_else(|| panic!("no check {check}")).status
    }

    /// A robot's host set up for the loop: PREEMPT_RT, CPU 1 isolated and tickless, every IRQ on
    /// CPU 0, performance governor, the deep idle state disabled, no throttling, no timer
    /// migration, no swap, bare metal.
    fn good(t: &Tree) {
        t.file("/proc/sys/kernel/version", "#1 SMP PREEMPT_RT Thu Jan 1 00:00:00 UTC 2026\n")
            .file("/sys/kernel/realtime", "1\n")
            .file("/sys/devices/system/cpu/isolated", "1\n")
            .file("/sys/devices/system/cpu/nohz_full", "1\n")
            .file("/proc/irq/24/smp_affinity_list", "0\n")
            .file("/proc/irq/25/smp_affinity_list", "0\n")
            .file("/proc/irq/default_smp_affinity", "1\n")
            .file("/sys/devices/system/cpu/cpu1/cpufreq/scaling_governor", "performance\n")
            .file("/sys/devices/system/cpu/cpu1/cpuidle/state0/name", "POLL\n")
            .file("/sys/devices/system/cpu/cpu1/cpuidle/state0/latency", "0\n")
            .file("/sys/devices/system/cpu/cpu1/cpuidle/state2/name", "C6\n")
            .file("/sys/devices/system/cpu/cpu1/cpuidle/state2/latency", "133\n")
            .file("/sys/devices/system/cpu/cpu1/cpuidle/state2/disable", "1\n")
            .file("/proc/sys/kernel/sched_rt_runtime_us", "-1\n")
            .file("/proc/sys/kernel/sched_rt_period_us", "1000000\n")
            .file("/proc/sys/kernel/timer_migration", "0\n")
            .file("/proc/swaps", "Filename\t\t\t\tType\t\tSize\t\tUsed\t\tPriority\n")
            .file("/proc/cpuinfo", "processor\t: 0\nflags\t\t: fpu sse2 avx2\n")
            .file(
                "/proc/stat",
                "cpu  10 0 10 1000 0 0 0 0 0 0\ncpu0 5 0 5 500 0 0 0 0 0 0\ncpu1 5 0 5 500 0 0 0 0 0 0\n",
            );
    }

    #[test]
    fn a_host_set_up_for_the_loop_passes_every_check() {
        let t = Tree::new("good");
        good(&t);
        let f = examine(&t.host(), NEED, USER_WITH_LIMITS);
        assert!(f.iter().all(|x| x.status == Status::Ok), "{}", render(&f));
        assert!(passes(&f));
        assert!(render(&f).ends_with("doctor: nothing on this host would hurt the loop\n"));
    }

    /// Each thing a real-time engineer would change, one at a time on the good host: the finding
    /// it gives, and that only the ones that hurt the loop fail the check.
    #[test]
    fn each_setting_that_hurts_the_loop_is_found_with_its_fix() {
        let cases: [(&str, &str, &str, Status); 9] = [
            ("/sys/kernel/realtime", "0\n", "kernel preemption", Status::Hurts),
            ("/sys/devices/system/cpu/isolated", "\n", "isolated CPU", Status::Hurts),
            ("/sys/devices/system/cpu/nohz_full", "2-3\n", "tickless CPU", Status::Note),
            ("/proc/irq/25/smp_affinity_list", "0-1\n", "interrupts on the loop's CPU", Status::Hurts),
            ("/sys/devices/system/cpu/cpu1/cpufreq/scaling_governor", "powersave\n", "CPU frequency", Status::Hurts),
            ("/sys/devices/system/cpu/cpu1/cpuidle/state2/disable", "0\n", "idle states", Status::Note),
            ("/proc/sys/kernel/sched_rt_runtime_us", "950000\n", "RT throttling", Status::Note),
            ("/proc/sys/kernel/timer_migration", "1\n", "timer migration", Status::Note),
            ("/proc/cpuinfo", "flags\t\t: fpu hypervisor\n", "hypervisor", Status::Hurts),
        ];
        for (file, text, check, status) in cases {
            let t = Tree::new("one");
            good(&t);
            if file == "/sys/kernel/realtime" {
                t.file("/proc/sys/kernel/version", "#1 SMP PREEMPT_DYNAMIC Tue Jan  1 00:00:00 UTC 1980\n");
            }
            t.file(file, text);
            let f = examine(&t.host(), NEED, USER_WITH_LIMITS);
            assert_eq!(status_of(&f, check), status, "{file} = {text:?}:\n{}", render(&f));
            let changed: Vec<&Finding> = f.iter().filter(|x| x.status != Status::Ok).collect();
            assert_eq!(changed.len(), 1, "{file}: only {check} changes:\n{}", render(&f));
            assert!(changed[0].fix.is_some(), "{check} has a fix");
            assert_eq!(passes(&f), status != Status::Hurts, "{check}");
        }
        let t = Tree::new("dyn");
        good(&t);
        t.file("/sys/kernel/realtime", "0\n").file("/proc/sys/kernel/version", "#1 SMP PREEMPT_DYNAMIC Tue\n");
        let f = examine(&t.host(), NEED, USER_WITH_LIMITS);
        assert!(f[0].found.starts_with("PREEMPT_DYNAMIC, not PREEMPT_RT"), "{}", f[0].found);
        // Its mode: from the boot's preempt=, and from the scheduler's debugfs file where readable.
        t.file("/proc/cmdline", "console=ttyS0 quiet preempt=none rdinit=/x\n");
        let f = examine(&t.host(), NEED, USER_WITH_LIMITS);
        assert!(
            f[0].found.starts_with("PREEMPT_DYNAMIC in mode none (preempt= on the kernel command line)"),
            "{}",
            f[0].found
        );
        assert!(f[0].meaning.starts_with("no kernel preemption at all"), "{}", f[0].meaning);
        assert!(f[0].fix.as_deref().unwrap().ends_with("preempt=full on the kernel command line"));
        t.file("/sys/kernel/debug/sched/preempt", "none voluntary (full) lazy\n");
        let f = examine(&t.host(), NEED, USER_WITH_LIMITS);
        assert!(f[0].found.starts_with("PREEMPT_DYNAMIC in mode full (sched/preempt)"), "{}", f[0].found);
        assert!(!f[0].fix.as_deref().unwrap().contains("preempt=full"));
        t.file("/proc/cpuinfo", "flags\t\t: hypervisor\n").file("/proc/stat", "cpu1 100 0 0 800 0 0 0 100 0 0\n");
        let f = examine(&t.host(), NEED, USER_WITH_LIMITS);
        let vm = f.iter().find(|x| x.check == "hypervisor").unwrap();
        assert!(vm.found.contains("10.00 % of CPU 1's time stolen since boot"), "{}", vm.found);
    }

    /// A running DAMON thread hurts the loop where it may run on the loop's CPU; kept off it, it
    /// is a note; stopped, nothing.
    #[test]
    fn a_memory_monitor_thread_on_the_loops_cpu_is_found_with_its_pid() {
        let k = "/sys/kernel/mm/damon/admin/kdamonds/0";
        let t = Tree::new("damon");
        good(&t);
        t.file(&format!("{k}/state"), "on\n")
            .file(&format!("{k}/pid"), "4242\n")
            .file(&format!("{k}/contexts/0/operations"), "paddr\n")
            .file(&format!("{k}/contexts/0/monitoring_attrs/intervals/sample_us"), "500000\n")
            .file(&format!("{k}/contexts/0/schemes/0/action"), "pageout\n")
            .file("/proc/4242/status", "Name:\tkdamond.0\nCpus_allowed_list:\t0-1\n");
        let f = examine(&t.host(), NEED, USER_WITH_LIMITS);
        let d = f.iter().find(|x| x.check == "memory monitor (DAMON)").unwrap();
        assert_eq!(d.status, Status::Hurts, "{}", render(&f));
        assert_eq!(d.found, "kdamond 0 (pid 4242) on paddr, sampling every 500 ms, pageout, may run on CPUs [0, 1]");
        assert!(d.fix.as_deref().unwrap().contains("taskset -pc <the other CPUs> 4242"), "{d:?}");
        assert!(!passes(&f));
        t.file("/proc/4242/status", "Cpus_allowed_list:\t0\n");
        let f = examine(&t.host(), NEED, USER_WITH_LIMITS);
        assert_eq!(status_of(&f, "memory monitor (DAMON)"), Status::Note, "{}", render(&f));
        assert!(passes(&f));
        t.file(&format!("{k}/state"), "off\n");
        assert_eq!(status_of(&examine(&t.host(), NEED, USER_WITH_LIMITS), "memory monitor (DAMON)"), Status::Ok);
        // The reclaim module's own thread, its CPUs unreadable: assumed anywhere.
        t.file("/sys/module/damon_reclaim/parameters/enabled", "Y\n")
            .file("/sys/module/damon_reclaim/parameters/kdamond_pid", "77\n");
        let f = examine(&t.host(), NEED, USER_WITH_LIMITS);
        let d = f.iter().find(|x| x.check == "memory monitor (DAMON)").unwrap();
        assert_eq!((d.status, d.found.as_str()), (Status::Hurts, "damon_reclaim (pid 77) on, may run on unknown CPUs"));
    }

    #[test]
    fn the_processs_limits_are_judged_against_the_loops_needs() {
        let t = Tree::new("limits");
        good(&t);
        let capped = Limits { root: false, memlock_bytes: Some(8 << 20), rtprio: 0 };
        let f = examine(&t.host(), NEED, capped);
        assert_eq!(status_of(&f, "memory locking"), Status::Hurts);
        assert_eq!(status_of(&f, "real-time priority"), Status::Hurts);
        assert!(f.iter().any(|x| x.found == "RLIMIT_RTPRIO 0 < the loop's priority 80"));
        let f = examine(&t.host(), NEED, Limits { root: true, ..capped });
        assert!(passes(&f), "root ignores both limits:\n{}", render(&f));
    }

    #[test]
    fn cpu_lists_read_as_the_kernel_prints_them() {
        assert_eq!(parse_cpu_list("0-2,5\n"), Some(vec![0, 1, 2, 5]));
        assert_eq!(parse_cpu_list(""), Some(vec![]));
        assert_eq!(parse_cpu_list("x"), None);
    }

    /// This host, as it is: a VM without PREEMPT_RT (what CI and this machine are).
    #[test]
    fn this_host_is_examined_without_error() {
        let f = examine(&HostTree::at("/"), NEED, Limits::of_this_process());
        assert_eq!(f.len(), 13, "{}", render(&f));
    }
}
