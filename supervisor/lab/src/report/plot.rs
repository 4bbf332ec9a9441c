//! Figures as data, and one renderer for PNG and SVG (plotters, no system dependencies:
//! the committed DejaVu Sans is registered as the `sans-serif` family).
//!
//! A [`Figure`] is a grid of [`Panel`]s; a panel holds line, dashed and marker
//! [`Series`], [`Bars`] and text [`Note`]s in data coordinates. Building figures is plain
//! data work; only [`save`] touches plotters.

use plotters::coord::Shift;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

/// Ten distinguishable colours (the "tab10" palette).
pub const PALETTE: [RGBColor; 10] = [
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

/// The colour of agent `i` (1-based).
pub fn agent_color(i: usize) -> RGBColor {
    PALETTE[(i.max(1) - 1) % PALETTE.len()]
}

/// Near-black, for the target and truth.
pub const INK: RGBColor = RGBColor(20, 20, 20);
/// Grey, for references and snapshots.
pub const GREY: RGBColor = RGBColor(130, 130, 130);

/// The label of a time axis.
pub const T_LABEL: &str = "time t (s)";

/// Output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Raster, PNG.
    Png,
    /// Vector, SVG.
    Svg,
}

impl Format {
    /// The file extension.
    pub fn ext(self) -> &'static str {
        match self {
            Format::Png => "png",
            Format::Svg => "svg",
        }
    }
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stroke {
    /// A solid line.
    Line,
    /// A dashed line.
    Dashed,
    /// A filled circle at every point.
    Markers,
}

/// One set of points.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend entry (`None`: not in the legend).
    pub label: Option<String>,
    /// Data points; non-finite ones are dropped, and a line is broken where they were.
    pub points: Vec<(f64, f64)>,
    /// Colour.
    pub color: RGBColor,
    /// Line, dashed or markers.
    pub stroke: Stroke,
    /// Line width or marker radius, px.
    pub width: u32,
}

impl Series {
    /// A solid line.
    pub fn line(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Series {
        Series { label: Some(label.into()), points, color, stroke: Stroke::Line, width: 2 }
    }

    /// A dashed line.
    pub fn dashed(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Series {
        Series { label: Some(label.into()), points, color, stroke: Stroke::Dashed, width: 2 }
    }

    /// Markers.
    pub fn markers(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Series {
        Series { label: Some(label.into()), points, color, stroke: Stroke::Markers, width: 2 }
    }

    /// Without a legend entry.
    pub fn unlabeled(mut self) -> Series {
        self.label = None;
        self
    }

    /// With width (or marker radius) `w`.
    pub fn width(mut self, w: u32) -> Series {
        self.width = w;
        self
    }
}

/// A bar from x0 to x1 of height `height`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bar {
    /// Left edge.
    pub x0: f64,
    /// Right edge.
    pub x1: f64,
    /// Height (from 0).
    pub height: f64,
}

/// A set of bars of one colour.
#[derive(Debug, Clone)]
pub struct Bars {
    /// Legend entry.
    pub label: Option<String>,
    /// The bars.
    pub bars: Vec<Bar>,
    /// Colour.
    pub color: RGBColor,
}

/// Text at a point in data coordinates (its left end, vertically centred).
#[derive(Debug, Clone)]
pub struct Note {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// The text.
    pub text: String,
}

/// One chart.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    /// Title above the chart.
    pub title: String,
    /// x-axis label, with its unit.
    pub x_label: String,
    /// y-axis label, with its unit.
    pub y_label: String,
    /// Lines and markers, drawn in order.
    pub series: Vec<Series>,
    /// Bars, drawn first.
    pub bars: Vec<Bars>,
    /// Text.
    pub notes: Vec<Note>,
    /// One metre is as long on both axes (trajectories).
    pub equal_aspect: bool,
    /// The y range includes 0 (bars, histograms).
    pub y_from_zero: bool,
    /// No tick labels on the x axis (categories named by notes instead).
    pub hide_x_ticks: bool,
    /// Logarithmic x axis (positive x only).
    pub log_x: bool,
}

/// A titled grid of panels.
#[derive(Debug, Clone)]
pub struct Figure {
    /// File stem.
    pub name: String,
    /// Title over the whole figure.
    pub title: String,
    /// Panels, row by row.
    pub panels: Vec<Panel>,
    /// Panels per row.
    pub columns: usize,
    /// Size, px.
    pub size: (u32, u32),
}

/// Why a figure could not be written.
#[derive(Debug, thiserror::Error)]
#[error("drawing {path}: {message}")]
pub struct PlotError {
    /// The file.
    pub path: String,
    /// What plotters said.
    pub message: String,
}

static FONT: &[u8] = include_bytes!("../../../../assets/fonts/DejaVuSans.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is committed and known good; a failure would show as missing text.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Writes `fig` to `dir/<name>.<ext>` and returns the path.
pub fn save(fig: &Figure, dir: &Path, format: Format) -> Result<PathBuf, PlotError> {
    register_font();
    let path = dir.join(format!("{}.{}", fig.name, format.ext()));
    let err = |message: String| PlotError { path: path.display().to_string(), message };
    match format {
        Format::Png => {
            let font = ab_glyph::FontRef::try_from_slice(FONT).map_err(|e| err(e.to_string()))?;
            let root =
                super::png::PngBackend::new(BitMapBackend::new(&path, fig.size), font).into_drawing_area();
            draw(&root, fig).map_err(err)?;
            root.present().map_err(|e| err(e.to_string()))?;
        }
        Format::Svg => {
            let root = SVGBackend::new(&path, fig.size).into_drawing_area();
            draw(&root, fig).map_err(err)?;
            root.present().map_err(|e| err(e.to_string()))?;
        }
    }
    Ok(path)
}

const MARGIN: u32 = 14;
const X_LABEL_AREA: u32 = 52;
const Y_LABEL_AREA: u32 = 84;

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &Figure) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(&fig.title, ("sans-serif", 26)).map_err(e)?.margin(10, 0, 0, 0);
    let cols = fig.columns.max(1);
    let rows = fig.panels.len().div_ceil(cols).max(1);
    let areas = root.split_evenly((rows, cols));
    for (panel, area) in fig.panels.iter().zip(areas.iter()) {
        draw_panel(area, panel)?;
    }
    Ok(())
}

/// The finite points of a panel.
fn all_points(p: &Panel) -> impl Iterator<Item = (f64, f64)> + '_ {
    let bars = p.bars.iter().flat_map(|b| b.bars.iter().flat_map(|b| [(b.x0, b.height), (b.x1, 0.0)]));
    p.series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .chain(bars)
        .chain(p.notes.iter().map(|n| (n.x, n.y)))
        .filter(|(x, y)| x.is_finite() && y.is_finite())
}

fn padded(lo: f64, hi: f64, frac: f64) -> (f64, f64) {
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    let span = hi - lo;
    if span <= 1e-12 * lo.abs().max(hi.abs()).max(1e-300) {
        let d = (lo.abs() * 0.05).max(1e-3);
        return (lo - d, hi + d);
    }
    (lo - frac * span, hi + frac * span)
}

/// The axis ranges of a panel: the data, padded; for equal aspect, widened to the pixel
/// ratio of the plotting area `dims`.
pub fn ranges(p: &Panel, dims: (u32, u32)) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in all_points(p) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if p.y_from_zero {
        y0 = y0.min(0.0);
        y1 = y1.max(0.0);
    }
    let (x0, x1) = if p.log_x && x0 > 0.0 { (x0 / 1.25, x1 * 1.25) } else { padded(x0, x1, 0.02) };
    let (y0, y1) =
        if p.y_from_zero && y0 >= 0.0 { (0.0, padded(y0, y1, 0.08).1) } else { padded(y0, y1, 0.06) };
    if !p.equal_aspect || dims.0 == 0 || dims.1 == 0 {
        return ((x0, x1), (y0, y1));
    }
    // Metres per pixel, the larger of the two, on both axes.
    let per_px = ((x1 - x0) / dims.0 as f64).max((y1 - y0) / dims.1 as f64);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let (hx, hy) = (per_px * dims.0 as f64 / 2.0, per_px * dims.1 as f64 / 2.0);
    ((cx - hx, cx + hx), (cy - hy, cy + hy))
}

/// The legend's size as fractions of the plotting area `dims` (15 px labels, 8 px margins).
fn legend_box(p: &Panel, dims: (u32, u32)) -> (f64, f64) {
    let labels: Vec<&str> = p
        .series
        .iter()
        .filter_map(|s| s.label.as_deref())
        .chain(p.bars.iter().filter_map(|b| b.label.as_deref()))
        .collect();
    let chars = labels.iter().map(|l| l.chars().count()).max().unwrap_or(0) as f64;
    let w_px = 8.6 * chars + 56.0;
    let h_px = 20.0 * labels.len() as f64 + 24.0;
    ((w_px / dims.0.max(1) as f64).min(1.0), (h_px / dims.1.max(1) as f64).min(1.0))
}

/// Data points under the legend in each corner; the emptiest corner and its count.
fn legend_corner(
    p: &Panel,
    xr: (f64, f64),
    yr: (f64, f64),
    size: (f64, f64),
) -> (SeriesLabelPosition, usize) {
    let (w, h) = size;
    let count = |left: bool, top: bool| {
        all_points(p)
            .filter(|&(x, y)| {
                let u = if p.log_x && x > 0.0 && xr.0 > 0.0 {
                    (x / xr.0).ln() / (xr.1 / xr.0).ln()
                } else {
                    (x - xr.0) / (xr.1 - xr.0)
                };
                let v = (y - yr.0) / (yr.1 - yr.0);
                let in_x = if left { u <= w } else { u >= 1.0 - w };
                let in_y = if top { v >= 1.0 - h } else { v <= h };
                in_x && in_y
            })
            .count()
    };
    let options = [
        (SeriesLabelPosition::UpperRight, count(false, true)),
        (SeriesLabelPosition::UpperLeft, count(true, true)),
        (SeriesLabelPosition::LowerRight, count(false, false)),
        (SeriesLabelPosition::LowerLeft, count(true, false)),
    ];
    options.into_iter().min_by_key(|(_, c)| *c).unwrap_or((SeriesLabelPosition::UpperRight, 0))
}

/// The ranges and the legend's corner: where every corner would cover data, the y range
/// grows upwards until the legend fits above the data.
fn layout(p: &Panel, dims: (u32, u32)) -> ((f64, f64), (f64, f64), SeriesLabelPosition) {
    let (xr, yr) = ranges(p, dims);
    let size = legend_box(p, dims);
    let (pos, covered) = legend_corner(p, xr, yr, size);
    if covered == 0 || p.equal_aspect || size.1 > 0.6 {
        return (xr, yr, pos);
    }
    let yr = (yr.0, yr.0 + (yr.1 - yr.0) / (1.0 - size.1 - 0.02));
    let (pos, _) = legend_corner(p, xr, yr, size);
    (xr, yr, pos)
}

/// Splits a polyline where a point is not finite.
fn runs(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut out = vec![Vec::new()];
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() {
            if let Some(last) = out.last_mut() {
                last.push((x, y));
            }
        } else if out.last().is_some_and(|l| !l.is_empty()) {
            out.push(Vec::new());
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

/// A tick label; `span` is the axis range (a value within 1e-9 of it from 0 is 0).
fn tick_label(v: f64, span: f64) -> String {
    let v = if v.abs() < 1e-9 * span.abs() { 0.0 } else { v };
    let a = v.abs();
    let s = if a == 0.0 {
        "0".to_string()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.1e}")
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.3}")
    };
    let s = if s.contains('.') && !s.contains('e') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    if s == "-0" { "0".to_string() } else { s }
}

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &Panel) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let area = area.titled(&p.title, ("sans-serif", 19)).map_err(e)?;
    let (w, h) = area.dim_in_pixel();
    let dims = (w.saturating_sub(2 * MARGIN + Y_LABEL_AREA), h.saturating_sub(2 * MARGIN + X_LABEL_AREA));
    let (xr, yr, legend_pos) = layout(p, dims);
    let mut builder = ChartBuilder::on(&area);
    builder.margin(MARGIN).x_label_area_size(X_LABEL_AREA).y_label_area_size(Y_LABEL_AREA);
    if p.log_x {
        let lo = xr.0.max(xr.1 * 1e-6).max(f64::MIN_POSITIVE);
        let chart = builder.build_cartesian_2d((lo..xr.1).log_scale(), yr.0..yr.1).map_err(e)?;
        fill(chart, p, (lo, xr.1), yr, legend_pos)
    } else {
        let chart = builder.build_cartesian_2d(xr.0..xr.1, yr.0..yr.1).map_err(e)?;
        fill(chart, p, xr, yr, legend_pos)
    }
}

/// Draws the mesh, the data and the legend of `p` on `chart`.
fn fill<'a, DB: DrawingBackend + 'a, X>(
    mut chart: ChartContext<'a, DB, Cartesian2d<X, RangedCoordf64>>,
    p: &Panel,
    xr: (f64, f64),
    yr: (f64, f64),
    legend_pos: SeriesLabelPosition,
) -> Result<(), String>
where
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let fmt_x = |v: &f64| tick_label(*v, xr.1 - xr.0);
    let fmt_y = |v: &f64| tick_label(*v, yr.1 - yr.0);
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(p.x_label.as_str())
        .y_desc(p.y_label.as_str())
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .light_line_style(RGBColor(240, 240, 240))
        .bold_line_style(RGBColor(214, 214, 214))
        .x_label_formatter(&fmt_x)
        .y_label_formatter(&fmt_y)
        .x_labels(8)
        .y_labels(8);
    if p.hide_x_ticks {
        mesh.x_labels(0);
    }
    mesh.draw().map_err(e)?;
    let mut labelled = 0;
    for b in &p.bars {
        let color = b.color;
        let a = chart
            .draw_series(
                b.bars
                    .iter()
                    .map(|r| Rectangle::new([(r.x0, 0.0), (r.x1, r.height)], color.mix(0.75).filled())),
            )
            .map_err(e)?;
        if let Some(l) = &b.label {
            labelled += 1;
            a.label(l.as_str())
                .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 18, y + 6)], color.filled()));
        }
    }
    for s in &p.series {
        let color = s.color;
        let style = color.stroke_width(s.width);
        let anno = match s.stroke {
            Stroke::Line => {
                let mut last = None;
                for run in runs(&s.points) {
                    last = Some(chart.draw_series(LineSeries::new(run, style)).map_err(e)?);
                }
                last
            }
            Stroke::Dashed => {
                let mut last = None;
                for run in runs(&s.points) {
                    last = Some(chart.draw_series(DashedLineSeries::new(run, 9, 6, style)).map_err(e)?);
                }
                last
            }
            Stroke::Markers => {
                let r = s.width;
                let pts: Vec<(f64, f64)> =
                    s.points.iter().copied().filter(|(x, y)| x.is_finite() && y.is_finite()).collect();
                Some(
                    chart
                        .draw_series(pts.into_iter().map(move |pt| Circle::new(pt, r, color.filled())))
                        .map_err(e)?,
                )
            }
        };
        if let (Some(a), Some(l)) = (anno, &s.label) {
            labelled += 1;
            let stroke = s.stroke;
            a.label(l.as_str()).legend(move |(x, y)| -> DynElement<'static, DB, (i32, i32)> {
                match stroke {
                    Stroke::Markers => Circle::new((x + 9, y), 4, color.filled()).into_dyn(),
                    Stroke::Line => {
                        PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(3)).into_dyn()
                    }
                    Stroke::Dashed => {
                        DashedPathElement::new(vec![(x, y), (x + 22, y)], 7, 4, color.stroke_width(3))
                            .into_dyn()
                    }
                }
            });
        }
    }
    chart
        .draw_series(p.notes.iter().map(|n| {
            Text::new(
                n.text.clone(),
                (n.x, n.y),
                ("sans-serif", 14).into_font().color(&INK).pos(Pos::new(HPos::Left, VPos::Center)),
            )
        }))
        .map_err(e)?;
    if labelled > 0 {
        chart
            .configure_series_labels()
            .position(legend_pos)
            .background_style(WHITE.mix(0.88))
            .border_style(RGBColor(160, 160, 160))
            .label_font(("sans-serif", 15))
            .margin(8)
            .draw()
            .map_err(e)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_aspect_ranges_give_one_scale_on_both_axes() {
        let p = Panel {
            series: vec![Series::line("a", INK, vec![(0.0, 0.0), (300.0, 50.0)])],
            equal_aspect: true,
            ..Panel::default()
        };
        let ((x0, x1), (y0, y1)) = ranges(&p, (800, 600));
        let (sx, sy) = ((x1 - x0) / 800.0, (y1 - y0) / 600.0);
        assert!((sx - sy).abs() < 1e-12 * sx, "{sx} vs {sy}");
        assert!(x0 <= 0.0 && x1 >= 300.0 && y0 <= 0.0 && y1 >= 50.0);
    }

    #[test]
    fn a_line_is_broken_where_a_value_is_missing() {
        let r = runs(&[(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0), (3.0, 4.0)]);
        assert_eq!(r, vec![vec![(0.0, 1.0)], vec![(2.0, 3.0), (3.0, 4.0)]]);
    }

    #[test]
    fn a_legend_that_would_cover_data_everywhere_gets_room_above_it() {
        let pts: Vec<(f64, f64)> = (0..=100).map(|i| (i as f64, (i as f64 / 8.0).sin())).collect();
        let wide: Vec<(f64, f64)> = pts.iter().map(|&(x, y)| (x, -y)).collect();
        let p = Panel {
            series: vec![Series::line("a", INK, pts), Series::line("b", GREY, wide)],
            ..Panel::default()
        };
        let (xr, yr, pos) = layout(&p, (800, 500));
        assert_eq!(legend_corner(&p, xr, yr, legend_box(&p, (800, 500))), (pos, 0));
    }

    #[test]
    fn the_legend_goes_to_the_emptiest_corner() {
        // Data fill the top right: the legend must go elsewhere.
        let pts: Vec<(f64, f64)> = (0..100).map(|i| (50.0 + i as f64 / 2.0, 50.0 + i as f64 / 2.0)).collect();
        let p = Panel { series: vec![Series::markers("d", INK, pts)], ..Panel::default() };
        assert_ne!(
            legend_corner(&p, (0.0, 100.0), (0.0, 100.0), (0.3, 0.2)).0,
            SeriesLabelPosition::UpperRight
        );
    }

    #[test]
    fn tick_labels_are_short() {
        assert_eq!(tick_label(2.0, 10.0), "2");
        assert_eq!(tick_label(-0.25, 1.0), "-0.25");
        assert_eq!(tick_label(150.0, 300.0), "150");
        assert_eq!(tick_label(1.5e-5, 1e-4), "1.5e-5");
        assert_eq!(tick_label(3.5e-18, 0.04), "0");
    }
}
