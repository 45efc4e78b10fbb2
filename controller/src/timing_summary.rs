//! The once-per-second [`TimingSummary`], computed off the real-time thread.
//!
//! Why: a percentile of an HdrHistogram walks its count array (tens of microseconds for the
//! loop's 1 ns .. 10 s, 3-digit histograms). Done in the 1 kHz SCHED_FIFO thread once per second,
//! that one cycle in a thousand *is* the execution time's p99.9. So the loop only pushes one
//! [`CycleRecord`] per cycle into a wait-free single-producer single-consumer ring (`rtrb`: no
//! lock, no allocation, no system call), and a normal-priority thread pinned to the logger's CPU
//! drains it, keeps its own histograms and hands a finished summary back through a second ring.
//! The loop publishes that summary (one loan) in the cycle where it finds it. A full ring drops
//! the record and counts it ([`SummaryFeed::dropped`]): the loop never waits for the helper.
//!
//! The run's own histograms (the end-of-run report, the `.hgrm` files) stay in the loop thread
//! and are not touched by this: the summary is a live view, the report is the record.

use flexjoint_common::clock::{monotonic_ns, sleep_until_ns};
use flexjoint_common::rt::{RtReport, pin_current_thread};
use flexjoint_common::samples::TimingSummary;
use flexjoint_common::timing::{Percentiles, new_histogram};
use rtrb::{Consumer, Producer, RingBuffer};
use std::thread::JoinHandle;

/// What one cycle tells the summary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleRecord {
    /// Wake-up latency of the cycle [ns].
    pub wake_latency_ns: u64,
    /// Execution time [ns]; None when no command was computed from a new sample.
    pub exec_ns: Option<u64>,
    /// Tracking error of the cycle [Nm]; None when there was none.
    pub e_nm: Option<f64>,
    /// Cycles run so far (this one included).
    pub cycles: u64,
    /// Periods skipped so far.
    pub missed_periods: u64,
}

/// Records the helper may lag behind by (4 s at 1 kHz) before the loop drops one.
const RECORD_RING: usize = 4096;

/// The loop thread's end: push records, take finished summaries.
#[derive(Debug)]
pub struct SummaryFeed {
    records: Producer<CycleRecord>,
    summaries: Consumer<TimingSummary>,
    dropped: u64,
}

impl SummaryFeed {
    /// Hand one cycle's record to the helper (never blocks; a full ring drops and counts it).
    #[inline]
    pub fn push(&mut self, r: CycleRecord) {
        if self.records.push(r).is_err() {
            self.dropped += 1;
        }
    }

    /// A finished summary, if the helper has one ready.
    #[inline]
    pub fn ready(&mut self) -> Option<TimingSummary> {
        self.summaries.pop().ok()
    }

    /// Records dropped because the helper fell 4 s behind.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// The helper thread; stops when the [`SummaryFeed`] is dropped (or with [`SummaryWorker::join`]).
#[derive(Debug)]
pub struct SummaryWorker {
    handle: Option<JoinHandle<()>>,
    /// Whether pinning the helper to its CPU was granted (a refusal is harmless: it runs at
    /// normal priority either way, but it is reported).
    pub rt: RtReport,
}

impl SummaryWorker {
    /// Wait for the helper to finish (after the feed was dropped).
    pub fn join(mut self) {
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Start the helper on `cpu`, summarising every `interval_ns`.
pub fn spawn(cpu: usize, interval_ns: u64) -> std::io::Result<(SummaryFeed, SummaryWorker)> {
    let (records_tx, records_rx) = RingBuffer::new(RECORD_RING);
    let (summaries_tx, summaries_rx) = RingBuffer::new(4);
    let (rt_tx, rt_rx) = std::sync::mpsc::channel();
    let handle = std::thread::Builder::new().name("fj-timing-summary".into()).spawn(move || {
        let mut rt = RtReport::default();
        pin_current_thread(cpu, &mut rt);
        let _ = rt_tx.send(rt);
        summarise(records_rx, summaries_tx, interval_ns);
    })?;
    let rt = rt_rx.recv().unwrap_or_default();
    Ok((
        SummaryFeed { records: records_tx, summaries: summaries_rx, dropped: 0 },
        SummaryWorker { handle: Some(handle), rt },
    ))
}

/// The helper's loop: drain, and every `interval_ns` hand back a summary.
fn summarise(mut records: Consumer<CycleRecord>, mut out: Producer<TimingSummary>, interval_ns: u64) {
    let mut wake = new_histogram();
    let mut exec = new_histogram();
    let mut summary = TimingSummary::default();
    let (mut sum_e2, mut n_e) = (0.0f64, 0u64);
    // Drain ten times per summary so the ring never holds more than a tenth of its capacity.
    let step = (interval_ns / 10).max(1);
    let mut next_summary = monotonic_ns() + interval_ns;
    let mut next_drain = monotonic_ns() + step;
    loop {
        sleep_until_ns(next_drain);
        next_drain += step;
        let abandoned = records.is_abandoned();
        while let Ok(r) = records.pop() {
            wake.saturating_record(r.wake_latency_ns);
            if let Some(x) = r.exec_ns {
                exec.saturating_record(x);
            }
            if let Some(e) = r.e_nm {
                sum_e2 += e * e;
                n_e += 1;
            }
            summary.cycles = r.cycles;
            summary.missed_periods = r.missed_periods;
        }
        if abandoned {
            return;
        }
        let now = monotonic_ns();
        if now < next_summary {
            continue;
        }
        while next_summary <= now {
            next_summary += interval_ns;
        }
        let (w, x) = (Percentiles::of(&wake), Percentiles::of(&exec));
        summary.stamp_ns = now;
        summary.wake_p50_ns = w.p50_ns;
        summary.wake_p99_ns = w.p99_ns;
        summary.wake_max_ns = w.max_ns;
        summary.exec_p99_ns = x.p99_ns;
        summary.exec_max_ns = x.max_ns;
        summary.rms_e_nm = if n_e > 0 { (sum_e2 / n_e as f64).sqrt() } else { 0.0 };
        (sum_e2, n_e) = (0.0, 0);
        if out.push(summary).is_ok() {
            summary.seq += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_of_known_records() {
        let (mut feed, worker) = spawn(0, 50_000_000).unwrap();
        // 100 cycles: wake latency 1..=100 us, exec 2 us on even cycles, e = +-3 Nm.
        for i in 1..=100u64 {
            feed.push(CycleRecord {
                wake_latency_ns: i * 1000,
                exec_ns: (i % 2 == 0).then_some(2000),
                e_nm: Some(if i % 2 == 0 { 3.0 } else { -3.0 }),
                cycles: i,
                missed_periods: i / 10,
            });
        }
        let deadline = monotonic_ns() + 5_000_000_000;
        let s = loop {
            if let Some(s) = feed.ready() {
                break s;
            }
            assert!(monotonic_ns() < deadline, "no summary within 5 s");
            std::thread::sleep(std::time::Duration::from_millis(5));
        };
        assert_eq!((s.seq, s.cycles, s.missed_periods), (0, 100, 10));
        // HdrHistogram at 3 significant digits: within 0.1 %.
        assert!((s.wake_p50_ns as f64 - 50_000.0).abs() <= 50.0, "{s:?}");
        assert!((s.wake_max_ns as f64 - 100_000.0).abs() <= 100.0, "{s:?}");
        assert!((s.exec_max_ns as f64 - 2000.0).abs() <= 2.0, "{s:?}");
        assert!((s.rms_e_nm - 3.0).abs() < 1e-12, "{s:?}");
        assert_eq!(feed.dropped(), 0);
        drop(feed);
        worker.join();
    }

    #[test]
    fn a_full_ring_drops_and_counts_never_blocks() {
        // The helper summarises once an hour and drains every 6 min: the ring fills.
        let (mut feed, worker) = spawn(0, 3_600_000_000_000).unwrap();
        let r = CycleRecord { wake_latency_ns: 1, exec_ns: None, e_nm: None, cycles: 1, missed_periods: 0 };
        for _ in 0..RECORD_RING + 10 {
            feed.push(r);
        }
        assert_eq!(feed.dropped(), 10);
        drop(feed);
        // The helper notices the abandoned ring at its next drain; don't wait 6 min for it.
        std::mem::forget(worker);
    }
}
