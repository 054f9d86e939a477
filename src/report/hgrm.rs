//! Reads an `.hgrm` file: HdrHistogram's percentile distribution text
//! (`outputPercentileDistribution`), as [`crate::latency::percentile_distribution`] writes it:
//! a header line, one `value percentile total_count [1/(1-percentile)]` line per step, and a
//! `#[…]` footer whose `#[Unit    = microseconds]` line names the values' unit.

use super::ReportError;
use std::path::Path;

/// The unit assumed for a file without a `#[Unit = …]` line (the files of earlier versions,
/// whose values were microseconds as the README says).
pub const DEFAULT_UNIT: &str = "microseconds";

/// One percentile curve.
#[derive(Debug, Clone, PartialEq)]
pub struct PercentileCurve {
    /// `(percentile in [0, 1], value)` per line, in file order.
    pub points: Vec<(f64, f64)>,
    /// The values' unit as the file names it (`microseconds`), or [`DEFAULT_UNIT`].
    pub unit: String,
    /// Whether the unit came from the file (false: assumed).
    pub unit_stated: bool,
    /// Samples recorded (the last line's total count).
    pub count: u64,
}

impl PercentileCurve {
    /// The unit's symbol for axis labels: `µs` for microseconds, `ns`, `ms`, or the name.
    pub fn unit_symbol(&self) -> &str {
        match self.unit.as_str() {
            "microseconds" => "µs",
            "nanoseconds" => "ns",
            "milliseconds" => "ms",
            "seconds" => "s",
            other => other,
        }
    }

    /// The largest value (the last line's).
    pub fn max(&self) -> Option<f64> {
        self.points.last().map(|p| p.1)
    }
}

/// Reads the `.hgrm` file at `path`; errors name it and the line.
pub fn read_hgrm(path: &Path) -> Result<PercentileCurve, ReportError> {
    let text = std::fs::read_to_string(path).map_err(|source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_hgrm(&text).map_err(|(line, reason)| ReportError::Data {
        path: path.to_path_buf(),
        reason: format!("line {line}: {reason}"),
    })
}

/// Parses `.hgrm` text; an error is `(1-based line, what is wrong)`.
pub fn parse_hgrm(text: &str) -> Result<PercentileCurve, (usize, String)> {
    let mut points = Vec::new();
    let mut unit = None;
    let mut count = 0u64;
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let trimmed = line.trim();
        if trimmed.is_empty() || trimmed.starts_with("Value") {
            continue;
        }
        if let Some(footer) = trimmed.strip_prefix("#[") {
            if let Some(u) = footer.strip_prefix("Unit") {
                let name = u.trim_start().trim_start_matches('=').trim();
                unit = Some(name.trim_end_matches(']').trim().to_string());
            }
            continue;
        }
        let fields: Vec<&str> = trimmed.split_whitespace().collect();
        if !(3..=4).contains(&fields.len()) {
            return Err((
                line_no,
                format!(
                    "expected 3 or 4 columns (value, percentile, total count), got {trimmed:?}"
                ),
            ));
        }
        let number = |s: &str, what: &str| -> Result<f64, (usize, String)> {
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .ok_or_else(|| {
                    (
                        line_no,
                        format!("{what} {s:?} is not a non-negative number"),
                    )
                })
        };
        let value = number(fields[0], "the value")?;
        let q = number(fields[1], "the percentile")?;
        if q > 1.0 {
            return Err((line_no, format!("the percentile {q} must be at most 1")));
        }
        if points.last().is_some_and(|(pq, pv)| q < *pq || value < *pv) {
            return Err((
                line_no,
                "percentiles and values must not decrease from line to line".into(),
            ));
        }
        count = fields[2].parse().map_err(|_| {
            (
                line_no,
                format!("the total count {:?} is not a count", fields[2]),
            )
        })?;
        points.push((q, value));
    }
    if points.is_empty() {
        return Err((0, "no percentile lines (an empty histogram)".into()));
    }
    Ok(PercentileCurve {
        points,
        unit_stated: unit.is_some(),
        unit: unit.unwrap_or_else(|| DEFAULT_UNIT.to_string()),
        count,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::latency::LatencyRecorder;

    #[test]
    fn a_written_distribution_reads_back_with_its_unit_and_samples() {
        let mut r = LatencyRecorder::new();
        for ns in [1_000u64, 2_000, 3_000, 50_000] {
            r.record(ns);
        }
        let curve = parse_hgrm(&r.percentile_distribution()).unwrap();
        assert_eq!(curve.unit, "microseconds");
        assert!(curve.unit_stated);
        assert_eq!(curve.unit_symbol(), "µs");
        assert_eq!(curve.count, 4);
        assert_eq!(curve.points.first().unwrap().0, 0.0);
        assert_eq!(curve.points.last().unwrap().0, 1.0);
        // 50 µs is the largest sample (3 significant digits).
        assert!((curve.max().unwrap() - 50.0).abs() < 0.1, "{curve:?}");
    }

    #[test]
    fn bad_lines_are_named() {
        let e = parse_hgrm("Value Percentile TotalCount\n\n 1.0 0.5 3\n 0.5 0.9 4\n").unwrap_err();
        assert_eq!(e.0, 4, "{e:?}");
        let e = parse_hgrm(" 1.0 zero 3\n").unwrap_err();
        assert!(e.1.contains("percentile"), "{e:?}");
        assert!(parse_hgrm("#[Unit    = microseconds]\n").is_err());
        let old = parse_hgrm(" 1.0 0.5 3 2.0\n 2.0 1.0 4\n").unwrap();
        assert!(!old.unit_stated && old.unit == DEFAULT_UNIT);
    }
}
