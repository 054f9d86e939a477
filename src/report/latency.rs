//! The latency percentile curves of a run's `.hgrm` files, as HdrHistogram's plotter draws
//! them: the value against the percentile on a log axis of `1 / (1 − percentile)` (so 90 %,
//! 99 %, 99.9 % … are equally spaced), the value on a log axis in its unit.

use super::canvas::{colour, extent, legend, line_key, segments, text, tick, DrawResult, Figure};
use super::data::RunData;
use super::hgrm::PercentileCurve;
use crate::run_dir::RunFile;
use plotters::coord::Shift;
use plotters::prelude::*;

/// One `.hgrm` file's curve.
#[derive(Debug, Clone, PartialEq)]
pub struct LatencyLine {
    /// What was measured (`plant round trip`).
    pub label: String,
    /// The file (`plant-roundtrip.hgrm`).
    pub file: String,
    /// `(percentile in [0, 1), value)`: the file's lines below 100 % (whose `1/(1-p)` is
    /// finite), values in [`LatencySeries::unit`].
    pub points: Vec<(f64, f64)>,
    /// Samples in the file.
    pub count: u64,
    /// The largest value (the 100 % line).
    pub max: f64,
}

/// What the latency figure plots.
#[derive(Debug, Clone, PartialEq)]
pub struct LatencySeries {
    /// The unit's symbol, `µs`.
    pub unit: String,
    /// Whether every file stated its unit (otherwise the README's µs was assumed).
    pub unit_stated: bool,
    /// One per file.
    pub lines: Vec<LatencyLine>,
}

/// What `file` measured, for the legend.
pub fn describe(file: RunFile) -> &'static str {
    match file {
        RunFile::PlantRoundtripHgrm => "plant: query round trip (state sent → action received)",
        RunFile::PlantComputeHgrm => "plant: policy compute per query, as the replies report it",
        RunFile::PolicyComputeHgrm => "policy server: compute per query",
        _ => "latency",
    }
}

/// The curves of `run`'s `.hgrm` files; `None` if it has none (`pvi learn`, an experiment).
pub fn series(run: &RunData) -> Option<LatencySeries> {
    if run.latency.is_empty() {
        return None;
    }
    let unit = run.latency[0].1.unit_symbol().to_string();
    Some(LatencySeries {
        unit_stated: run.latency.iter().all(|(_, c)| c.unit_stated),
        lines: run
            .latency
            .iter()
            .map(|(file, curve)| line(*file, curve, &unit))
            .collect(),
        unit,
    })
}

/// The factor from `unit` to microseconds (1 for an unknown unit).
fn to_us(unit: &str) -> f64 {
    match unit {
        "ns" => 1e-3,
        "ms" => 1e3,
        "s" => 1e6,
        _ => 1.0,
    }
}

fn line(file: RunFile, curve: &PercentileCurve, unit: &str) -> LatencyLine {
    let scale = to_us(curve.unit_symbol()) / to_us(unit);
    LatencyLine {
        label: describe(file).to_string(),
        file: file.name().to_string(),
        points: curve
            .points
            .iter()
            .filter(|(q, _)| *q < 1.0)
            .map(|(q, v)| (*q, v * scale))
            .collect(),
        count: curve.count,
        max: curve.max().unwrap_or(0.0) * scale,
    }
}

impl LatencyLine {
    /// The value at percentile `q` (the first line at or above it; the max past the last).
    pub fn at(&self, q: f64) -> f64 {
        self.points
            .iter()
            .find(|(p, _)| *p >= q)
            .map_or(self.max, |(_, v)| *v)
    }
}

/// Values below this are drawn at it (the log axis has no 0), in the figure's unit.
const VALUE_FLOOR: f64 = 1e-3;

/// The horizontal position of percentile `q`: `log10(1 / (1 − q))`, so 0 %, 90 %, 99 %,
/// 99.9 % … are at 0, 1, 2, 3 ….
fn position(q: f64) -> f64 {
    (1.0 / (1.0 - q)).log10()
}

/// The percentile at a whole position (0 → `0%`, 1 → `90%`, 3 → `99.9%`); empty between.
fn percentile_tick(x: f64) -> String {
    if (x - x.round()).abs() > 1e-6 || x < -1e-6 {
        return String::new();
    }
    let decades = x.round() as usize;
    if decades == 0 {
        return "0%".into();
    }
    let p = 100.0 * (1.0 - 10f64.powi(-(decades as i32)));
    let decimals = decades.saturating_sub(2);
    format!("{p:.decimals$}%")
}

impl Figure for LatencySeries {
    fn size(&self) -> (u32, u32) {
        (1100, 650)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let (_, x_hi) = extent(
            self.lines
                .iter()
                .flat_map(|l| l.points.iter().map(|p| position(p.0))),
        );
        let (y_lo, y_hi) = extent(
            self.lines
                .iter()
                .flat_map(|l| l.points.iter().map(|p| p.1).chain([l.max])),
        );
        // At least to 99.9 %, and a whole decade past the last line.
        let x = 0.0..(x_hi.floor() + 1.0).max(3.0);
        let y = (y_lo.max(VALUE_FLOOR) / 1.5)..(y_hi.max(VALUE_FLOOR) * 1.5);
        let unit = &self.unit;
        let assumed = if self.unit_stated {
            ""
        } else {
            ", unit assumed"
        };
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!("latency percentiles ({unit}{assumed}; the .hgrm files)"),
                text(18.0),
            )
            .margin(14)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(x.clone(), y.log_scale())?;
        chart
            .configure_mesh()
            .x_desc(
                "percentile (log scale of 1/(1 − percentile): 90 %, 99 %, 99.9 % equally spaced)",
            )
            .x_labels(10 * x.end as usize + 1)
            .y_desc(format!("latency ({unit}, log scale)"))
            .x_label_formatter(&|v| percentile_tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .label_style(text(14.0))
            .axis_desc_style(text(16.0))
            .draw()?;
        let n = self.lines.len();
        for (i, l) in self.lines.iter().enumerate() {
            let c = colour(i);
            // Earlier lines wider, so a curve another one covers (the plant's and the policy
            // server's compute times are the same samples) still shows at its edges.
            let width = 2 + (n - 1 - i) as u32 * 3 / 2;
            let points: Vec<(f64, f64)> = l
                .points
                .iter()
                .map(|(q, v)| (position(*q), v.max(VALUE_FLOOR)))
                .collect();
            let label = format!(
                "{} — {}: n = {}, p50 {} {unit}, p99 {} {unit}, max {} {unit}",
                l.file,
                l.label,
                l.count,
                tick(l.at(0.5)),
                tick(l.at(0.99)),
                tick(l.max)
            );
            chart
                .draw_series(segments(&chart, &points, c.stroke_width(width)))?
                .label(label)
                .legend(line_key(c, width));
        }
        legend(&mut chart, SeriesLabelPosition::LowerRight, 13.0)
    }
}

#[cfg(test)]
mod tests {
    use super::percentile_tick;

    #[test]
    fn percentile_ticks_name_the_percentile() {
        assert_eq!(percentile_tick(0.0), "0%");
        assert_eq!(percentile_tick(0.5), "");
        assert_eq!(percentile_tick(1.0), "90%");
        assert_eq!(percentile_tick(2.0), "99%");
        assert_eq!(percentile_tick(3.0), "99.9%");
        assert_eq!(percentile_tick(5.0), "99.999%");
        assert!((super::position(0.99) - 2.0).abs() < 1e-12);
    }
}
