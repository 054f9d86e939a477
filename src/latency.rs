//! Latency recording in HDR histograms (ns resolution): percentile summaries, HdrHistogram's
//! percentile-distribution text format (`.hgrm`, read by the HdrHistogram plotter) and the
//! interval log (`.hlog`, one compressed histogram per reporting interval).

use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;
use std::time::{Duration, Instant, SystemTime};

/// Largest latency a histogram holds (longer samples saturate at this value): 60 s.
pub const MAX_LATENCY_NS: u64 = 60_000_000_000;

/// Percentiles of a latency distribution, in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct LatencySummary {
    /// Number of samples.
    pub count: u64,
    /// Median.
    pub p50_ns: u64,
    /// 90th percentile.
    pub p90_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// Largest sample.
    pub max_ns: u64,
    /// Mean.
    pub mean_ns: f64,
}

impl std::fmt::Display for LatencySummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let us = |ns: u64| ns as f64 / 1000.0;
        write!(
            f,
            "count {} p50 {:.1} µs p90 {:.1} µs p99 {:.1} µs p99.9 {:.1} µs max {:.1} µs",
            self.count,
            us(self.p50_ns),
            us(self.p90_ns),
            us(self.p99_ns),
            us(self.p999_ns),
            us(self.max_ns)
        )
    }
}

/// An empty histogram for 1 ns to [`MAX_LATENCY_NS`] at 3 significant digits (recording into
/// it with `saturating_record` never allocates).
pub fn latency_histogram() -> Histogram<u64> {
    // Constant, valid bounds: creation cannot fail.
    Histogram::new_with_bounds(1, MAX_LATENCY_NS, 3).expect("valid histogram bounds")
}

/// Records latencies without allocating, and keeps one histogram per reporting interval.
pub struct LatencyRecorder {
    total: Histogram<u64>,
    interval: Histogram<u64>,
    interval_started: Instant,
    started_at: SystemTime,
    started: Instant,
    intervals: Vec<(Duration, Duration, Histogram<u64>)>,
}

impl Default for LatencyRecorder {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyRecorder {
    /// An empty recorder for 1 ns to [`MAX_LATENCY_NS`] at 3 significant digits.
    pub fn new() -> Self {
        let now = Instant::now();
        Self {
            total: latency_histogram(),
            interval: latency_histogram(),
            interval_started: now,
            started_at: SystemTime::now(),
            started: now,
            intervals: Vec::new(),
        }
    }

    /// Records one latency (values past the range saturate; never allocates).
    #[inline]
    pub fn record(&mut self, ns: u64) {
        let ns = ns.max(1);
        self.total.saturating_record(ns);
        self.interval.saturating_record(ns);
    }

    /// Percentiles of everything recorded.
    pub fn summary(&self) -> LatencySummary {
        summarise(&self.total)
    }

    /// Percentiles of the current interval.
    pub fn interval_summary(&self) -> LatencySummary {
        summarise(&self.interval)
    }

    /// The histogram of everything recorded.
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.total
    }

    /// Closes the current interval (kept for the interval log) and starts a new one.
    pub fn rotate_interval(&mut self) {
        let now = Instant::now();
        let start = self.interval_started - self.started;
        let length = now - self.interval_started;
        let mut next = self.interval.clone();
        next.reset();
        let closed = std::mem::replace(&mut self.interval, next);
        self.intervals.push((start, length, closed));
        self.interval_started = now;
    }

    /// The whole distribution in HdrHistogram's percentile-distribution text format, values in
    /// microseconds.
    pub fn percentile_distribution(&self) -> String {
        percentile_distribution(&self.total, 1000.0)
    }

    /// Writes the `.hgrm` file of [`Self::percentile_distribution`], atomically.
    pub fn write_hgrm(&self, path: &Path) -> std::io::Result<()> {
        crate::durable::write_atomically(path, self.percentile_distribution().as_bytes())
    }

    /// Writes every closed interval (and the open one) as an HdrHistogram interval log, atomically.
    pub fn write_interval_log(&mut self, path: &Path, tag: &str) -> std::io::Result<()> {
        self.rotate_interval();
        let mut buf = Vec::new();
        let mut serializer = V2DeflateSerializer::new();
        {
            let mut builder = IntervalLogWriterBuilder::new();
            builder.add_comment("pvi latency log, values in ns");
            builder.with_start_time(self.started_at);
            let mut writer = builder.begin_log_with(&mut buf, &mut serializer)?;
            for (start, length, h) in &self.intervals {
                writer
                    .write_histogram(h, *start, *length, Tag::new(tag))
                    .map_err(|e| std::io::Error::other(e.to_string()))?;
            }
        }
        crate::durable::write_atomically(path, &buf)
    }
}

/// Percentiles of `h` (all zero when it is empty).
pub fn summarise(h: &Histogram<u64>) -> LatencySummary {
    if h.is_empty() {
        return LatencySummary::default();
    }
    LatencySummary {
        count: h.len(),
        p50_ns: h.value_at_quantile(0.5),
        p90_ns: h.value_at_quantile(0.9),
        p99_ns: h.value_at_quantile(0.99),
        p999_ns: h.value_at_quantile(0.999),
        max_ns: h.max(),
        mean_ns: h.mean(),
    }
}

/// HdrHistogram's `outputPercentileDistribution` text: one line per percentile step (five steps
/// per halving of the distance to 100 %), values divided by `scale`, then the summary footer,
/// whose last line names the unit of the values (recorded in ns: `scale` 1e3 gives µs).
pub fn percentile_distribution(h: &Histogram<u64>, scale: f64) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:>12} {:>14} {:>10} {:>14}\n",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    );
    let mut total = 0u64;
    for v in h.iter_quantiles(5) {
        total += v.count_since_last_iteration();
        let q = v.quantile_iterated_to();
        let value = h.highest_equivalent(v.value_iterated_to()) as f64 / scale;
        if q < 1.0 {
            let _ = writeln!(
                out,
                "{value:>12.3} {q:>2.12} {total:>10} {:>14.2}",
                1.0 / (1.0 - q)
            );
        } else {
            let _ = writeln!(out, "{value:>12.3} {q:>2.12} {total:>10}");
        }
    }
    let _ = writeln!(
        out,
        "#[Mean    = {:>12.3}, StdDeviation   = {:>12.3}]",
        h.mean() / scale,
        h.stdev() / scale
    );
    let _ = writeln!(
        out,
        "#[Max     = {:>12.3}, Total count    = {:>12}]",
        h.max() as f64 / scale,
        h.len()
    );
    let _ = writeln!(
        out,
        "#[Buckets = {:>12}, SubBuckets     = {:>12}]",
        h.buckets(),
        h.distinct_values()
    );
    let unit = [
        (1.0, "nanoseconds"),
        (1e3, "microseconds"),
        (1e6, "milliseconds"),
    ]
    .iter()
    .find(|(s, _)| *s == scale)
    .map_or_else(
        || format!("nanoseconds / {scale}"),
        |(_, name)| name.to_string(),
    );
    let _ = writeln!(out, "#[Unit    = {unit}]");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_percentiles_match_the_samples() {
        let mut r = LatencyRecorder::new();
        for ns in 1..=1000u64 {
            r.record(ns * 1000);
        }
        let s = r.summary();
        assert_eq!(s.count, 1000);
        // 3 significant digits: within 0.1 % of the exact order statistic.
        assert!((s.p50_ns as f64 - 500_000.0).abs() <= 500.0, "{s:?}");
        assert!((s.p99_ns as f64 - 990_000.0).abs() <= 990.0, "{s:?}");
        assert!((s.max_ns as f64 - 1_000_000.0).abs() <= 1000.0, "{s:?}");
    }

    #[test]
    fn hgrm_counts_every_sample_once() {
        let mut r = LatencyRecorder::new();
        for ns in [100u64, 2_000, 30_000, 30_000, 400_000] {
            r.record(ns);
        }
        let text = r.percentile_distribution();
        let last = text
            .lines()
            .rfind(|l| !l.starts_with('#') && !l.trim().is_empty())
            .unwrap();
        let cols: Vec<&str> = last.split_whitespace().collect();
        assert_eq!(cols[2], "5", "{text}");
        assert!(text.contains("Total count    =            5"), "{text}");
        // The file says its unit, and the values are in it: 400 µs is the largest sample.
        assert_eq!(
            text.lines().last(),
            Some("#[Unit    = microseconds]"),
            "{text}"
        );
        let max: f64 = last.split_whitespace().next().unwrap().parse().unwrap();
        assert!((max - 400.0).abs() <= 0.5, "{text}");
    }

    #[test]
    fn interval_log_reads_back_with_all_samples() {
        use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
        use hdrhistogram::serialization::Deserializer;
        let mut r = LatencyRecorder::new();
        for ns in 1..=50u64 {
            r.record(ns * 10);
        }
        r.rotate_interval();
        for ns in 1..=25u64 {
            r.record(ns * 100);
        }
        let dir = std::env::temp_dir().join(format!("pvi-latency-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("x.hlog");
        r.write_interval_log(&path, "test").unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let mut total = 0;
        let mut deserializer = Deserializer::new();
        for entry in IntervalLogIterator::new(&bytes) {
            if let Ok(LogEntry::Interval(h)) = entry {
                let decoded = base64::Engine::decode(
                    &base64::engine::general_purpose::STANDARD,
                    h.encoded_histogram(),
                )
                .unwrap();
                let hist: Histogram<u64> =
                    deserializer.deserialize(&mut decoded.as_slice()).unwrap();
                total += hist.len();
            }
        }
        assert_eq!(total, 75);
        std::fs::remove_dir_all(&dir).ok();
    }
}
