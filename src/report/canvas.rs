//! What every figure shares: the embedded font, the colours, and drawing one figure into a PNG
//! and an SVG file.
//!
//! The text is laid out and rasterised by plotters' `ab_glyph` backend from DejaVu Sans, which
//! the binary embeds (`assets/fonts/DejaVuSans.ttf`, Bitstream Vera licence beside it), so a
//! report needs no font or library on the machine.

use super::ReportError;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// DejaVu Sans 2.37 (see `assets/fonts/DejaVuSans-LICENSE.txt`).
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// The font family the figures name; registered as DejaVu Sans.
pub const FONT_FAMILY: &str = "sans-serif";

/// Ten distinguishable colours (the "tab10" palette), for episodes, seeds and variants.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// The colour of series `i` (the palette repeats after ten).
pub fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// The drawing error of a backend, as the report's error.
pub type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A figure: its size and how it draws itself on any plotters backend.
pub trait Figure {
    /// Width and height, pixels (SVG: user units).
    fn size(&self) -> (u32, u32);
    /// Draws the figure on `root` (already filled white).
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;
}

/// Registers the embedded font with plotters, once per process.
fn register_font() -> Result<(), ReportError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT_FAMILY, FontStyle::Normal, FONT).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(ReportError::Draw {
            path: PathBuf::from("assets/fonts/DejaVuSans.ttf"),
            reason: "the embedded font does not parse".into(),
        })
    }
}

/// Text style of `size` pixels in the report's font.
pub fn text(size: f64) -> TextStyle<'static> {
    (FONT_FAMILY, size).into_font().into()
}

/// Draws `figure` into `<stem>.png` and `<stem>.svg` and returns both paths.
pub fn render(figure: &impl Figure, stem: &Path) -> Result<[PathBuf; 2], ReportError> {
    register_font()?;
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    let failed = |path: &Path, e: &dyn std::fmt::Display| ReportError::Draw {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    {
        let root = BitMapBackend::new(&png, figure.size()).into_drawing_area();
        root.fill(&WHITE).map_err(|e| failed(&png, &e))?;
        figure.draw(&root).map_err(|e| failed(&png, &e))?;
        root.present().map_err(|e| failed(&png, &e))?;
    }
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, figure.size()).into_drawing_area();
        root.fill(&WHITE).map_err(|e| failed(&svg, &e))?;
        figure.draw(&root).map_err(|e| failed(&svg, &e))?;
        root.present().map_err(|e| failed(&svg, &e))?;
    }
    crate::durable::write_atomically(&svg, text.as_bytes()).map_err(|source| ReportError::Io {
        path: svg.clone(),
        source,
    })?;
    Ok([png, svg])
}

/// `lo..hi` widened by `share` of its length on each side (and to a unit span if empty), so
/// that lines at the edge stay visible.
pub fn padded(lo: f64, hi: f64, share: f64) -> std::ops::Range<f64> {
    let (lo, hi) = if lo.is_finite() && hi.is_finite() && hi >= lo {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    let span = if hi > lo { hi - lo } else { lo.abs().max(1.0) };
    (lo - share * span)..(hi + share * span)
}

/// The smallest and largest of `values` (`(inf, -inf)` when empty).
pub fn extent(values: impl IntoIterator<Item = f64>) -> (f64, f64) {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        })
}

/// A tick label: at most three significant digits, no trailing zeros (`0.05`, `2`, `1500`).
pub fn tick(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return "0".into();
    }
    let magnitude = v.abs().log10().floor() as i32;
    let decimals = (2 - magnitude).clamp(0, 8) as usize;
    let s = format!("{v:.decimals$}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    // A tick a rounding error below 0 (the grid of a range across 0) is 0.
    if s == "-0" {
        "0".into()
    } else {
        s
    }
}

/// A tick label for integer positions (episodes), empty between them.
pub fn integer_tick(v: f64) -> String {
    if (v - v.round()).abs() < 1e-6 {
        format!("{}", v.round() as i64)
    } else {
        String::new()
    }
}

/// `points` without those that land on the same pixel as the one before them in `chart`:
/// plotters' thick-line rasteriser divides by a segment's pixel length, so a zero-length
/// segment would draw a spike.
pub fn distinct_pixels<DB, CT>(
    chart: &ChartContext<'_, DB, CT>,
    points: &[(f64, f64)],
) -> Vec<(f64, f64)>
where
    DB: DrawingBackend,
    CT: CoordTranslate<From = (f64, f64)>,
{
    let mut last = None;
    let mut out = Vec::with_capacity(points.len());
    for p in points {
        let pixel = chart.as_coord_spec().translate(p);
        if last != Some(pixel) {
            out.push(*p);
            last = Some(pixel);
        }
    }
    out
}

/// The segments of the polyline `points` as separate two-point paths: a path that turns back
/// on itself (a robot braking past the goal) has no joint for the rasteriser to extend into a
/// spike. Points on the same pixel are merged first ([`distinct_pixels`]).
pub fn segments<DB, CT>(
    chart: &ChartContext<'_, DB, CT>,
    points: &[(f64, f64)],
    style: ShapeStyle,
) -> Vec<PathElement<(f64, f64)>>
where
    DB: DrawingBackend,
    CT: CoordTranslate<From = (f64, f64)>,
{
    distinct_pixels(chart, points)
        .windows(2)
        .map(|w| PathElement::new(vec![w[0], w[1]], style))
        .collect()
}

/// A chart with linear axes of `f64`.
pub type LinearChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A chart on a linear `x` × `y`, as every such panel of the report has it: `title` above,
/// the axes described (`x_desc`, `y_desc`, with their units) and labelled with [`tick`].
pub fn linear_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    title: &str,
    (x, y): (std::ops::Range<f64>, std::ops::Range<f64>),
    (x_desc, y_desc): (&str, &str),
) -> Result<LinearChart<'a, DB>, DrawingAreaErrorKind<DB::ErrorType>> {
    let mut chart = ChartBuilder::on(area)
        .caption(title, text(18.0))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(x, y)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .label_style(text(14.0))
        .axis_desc_style(text(16.0))
        .draw()?;
    Ok(chart)
}

/// The legend's key of a line of colour `c` and `width`.
pub fn line_key(c: RGBColor, width: u32) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(width))
}

/// Draws the legend of `chart`'s labelled series at `position` in `size`-pixel text.
pub fn legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
    size: f64,
) -> DrawResult<DB> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font(text(size))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()
}

/// A thin black dashed line from `from` to `to` (a threshold: the success radius, the goal).
pub fn dashed(
    from: (f64, f64),
    to: (f64, f64),
) -> DashedLineSeries<std::array::IntoIter<(f64, f64), 2>, i32> {
    DashedLineSeries::new([from, to], 8, 6, BLACK.stroke_width(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_short() {
        assert_eq!(tick(0.05), "0.05");
        assert_eq!(tick(2.0), "2");
        assert_eq!(tick(1500.0), "1500");
        assert_eq!(tick(0.123456), "0.123");
        assert_eq!(tick(-1e-17), "0");
        assert_eq!(integer_tick(3.0), "3");
        assert_eq!(integer_tick(2.5), "");
    }
}
