//! Loop-timing histograms and their reports.
//!
//! Every quantity is one `hdrhistogram` created before the loop with fixed bounds (1 ns .. 10 s,
//! 3 significant digits), so `saturating_record` never allocates. Definitions (all ns, on
//! CLOCK_MONOTONIC):
//! - **wake-up latency** = actual wake − deadline (what cyclictest reports);
//! - **period** = wake − previous wake (ideal: the control period);
//! - **execution time** = wake → command published;
//! - **sensor age** = command publish − stamp of the sensor sample it answers;
//! - **loop delay** (plant) = command arrival − stamp of the sensor sample it answers.
//!
//! Missed periods are *skipped and counted*, not back-filled: a 50 ms stall is one 50 ms sample
//! plus ~49 missed periods, and reports print the missed count next to every histogram
//! (coordinated omission is stated, not hidden).

use hdrhistogram::Histogram;
use std::fmt::Write as _;

/// Upper bound of every histogram [ns].
pub const MAX_TRACKABLE_NS: u64 = 10_000_000_000;

/// A histogram for nanosecond values, 1 ns .. 10 s, 3 significant digits.
pub fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_TRACKABLE_NS, 3).expect("static histogram bounds are valid")
}

/// One line of a percentile table [ns].
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Percentiles {
    /// Recorded values.
    pub count: u64,
    /// Minimum.
    pub min_ns: u64,
    /// Median.
    pub p50_ns: u64,
    /// 90th percentile.
    pub p90_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// 99.99th percentile.
    pub p9999_ns: u64,
    /// Maximum.
    pub max_ns: u64,
}

impl Percentiles {
    /// Read a histogram (allocation-free).
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            min_ns: h.min(),
            p50_ns: h.value_at_quantile(0.5),
            p90_ns: h.value_at_quantile(0.9),
            p99_ns: h.value_at_quantile(0.99),
            p999_ns: h.value_at_quantile(0.999),
            p9999_ns: h.value_at_quantile(0.9999),
            max_ns: h.max(),
        }
    }
}

/// A percentile table in µs, one row per named histogram.
pub fn percentile_table(rows: &[(&str, &Histogram<u64>)]) -> String {
    let read: Vec<(&str, Option<Percentiles>)> = rows.iter().map(|(n, h)| (*n, Some(Percentiles::of(h)))).collect();
    let rows: Vec<(&str, Option<&Percentiles>)> = read.iter().map(|(n, p)| (*n, p.as_ref())).collect();
    percentile_rows(&rows)
}

/// The one percentile-table renderer (µs): a header, then one row per name (`(no data)` where a
/// report lacks the histogram). Used for live histograms and for reports read back alike.
pub fn percentile_rows(rows: &[(&str, Option<&Percentiles>)]) -> String {
    let mut s = format!(
        "{:<18} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "[us]", "count", "min", "p50", "p90", "p99", "p99.9", "p99.99", "max"
    );
    let us = |v: u64| format!("{:.1}", v as f64 / 1000.0);
    for (name, p) in rows {
        let Some(p) = p else {
            let _ = writeln!(s, "{name:<18} (no data)");
            continue;
        };
        let _ = writeln!(
            s,
            "{:<18} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
            name,
            p.count,
            us(p.min_ns),
            us(p.p50_ns),
            us(p.p90_ns),
            us(p.p99_ns),
            us(p.p999_ns),
            us(p.p9999_ns),
            us(p.max_ns)
        );
    }
    s
}

/// The standard `.hgrm` percentile-distribution text (HdrHistogram's
/// `outputPercentileDistribution`), values in µs, readable by the HdrHistogram plotter.
pub fn hgrm(h: &Histogram<u64>) -> String {
    let scale = 1000.0;
    let mut s = format!("{:>12} {:>14} {:>10} {:>14}\n\n", "Value", "Percentile", "TotalCount", "1/(1-Percentile)");
    let mut total = 0u64;
    for v in h.iter_quantiles(5) {
        total += v.count_since_last_iteration();
        let q = v.quantile_iterated_to();
        let value = v.value_iterated_to() as f64 / scale;
        if q < 1.0 {
            let _ = writeln!(s, "{:12.3} {:2.12} {:10} {:14.2}", value, q, total, 1.0 / (1.0 - q));
        } else {
            let _ = writeln!(s, "{:12.3} {:2.12} {:10}", value, q, total);
        }
    }
    let _ = writeln!(s, "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]", h.mean() / scale, h.stdev() / scale);
    let _ = writeln!(s, "#[Max     = {:12.3}, Total count    = {:12}]", h.max() as f64 / scale, h.len());
    let _ = writeln!(s, "#[Buckets = {:12}, SubBuckets     = {:12}]", h.buckets(), h.distinct_values());
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut h = new_histogram();
        for v in 1..=10_000u64 {
            h.saturating_record(v * 1000); // 1 .. 10 000 µs
        }
        let p = Percentiles::of(&h);
        assert_eq!(p.count, 10_000);
        assert!((p.p50_ns as f64 - 5e6).abs() / 5e6 < 1e-3, "{p:?}");
        assert!((p.p99_ns as f64 - 9.9e6).abs() / 9.9e6 < 1e-3, "{p:?}");
        assert!((p.max_ns as f64 - 1e7).abs() / 1e7 < 1e-3);
    }

    #[test]
    fn saturating_record_clamps_instead_of_failing() {
        let mut h = new_histogram();
        h.saturating_record(u64::MAX);
        assert!(h.max() >= MAX_TRACKABLE_NS);
    }

    #[test]
    fn hgrm_ends_with_max_and_count() {
        let mut h = new_histogram();
        for v in [1000u64, 2000, 3000] {
            h.saturating_record(v);
        }
        let text = hgrm(&h);
        assert!(text.contains("Total count    =            3"), "{text}");
        assert!(text.lines().any(|l| l.trim_start().starts_with("3.00")), "{text}");
    }
}
