//! PNG figures of flexjoint runs: a small description of a figure (panels of lines, markers,
//! linear or log axes) and one renderer.
//!
//! Why a crate of its own: `report --plot` and `reproduce` draw the same kinds of figure, and the
//! rendering must work on a fresh machine — no fontconfig, no FreeType, no system fonts. plotters'
//! bitmap backend with `ab_glyph` text does that in pure Rust; the one font is DejaVu Sans, compiled
//! into the binary from the `dejavu` crate (Bitstream Vera licence, free to redistribute).
//!
//! The description ([`Figure`], [`Panel`], [`Line`]) holds plain data so the callers (which know
//! the physics) build it and tests can check it without decoding a PNG.
#![warn(missing_docs)]

pub mod figures;

use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

/// The font family every text in a figure uses (registered once, from the embedded DejaVu Sans).
const FONT: &str = "sans-serif";

/// Why a figure could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The figure is not drawable (no panels, no finite data in a panel, bad log range).
    #[error("figure {figure:?}: {detail}")]
    Invalid {
        /// The figure's title.
        figure: String,
        /// What is wrong.
        detail: String,
    },
    /// plotters failed to draw or to encode/write the PNG.
    #[error("cannot draw {path}: {detail}")]
    Draw {
        /// The PNG path.
        path: String,
        /// plotters' message.
        detail: String,
    },
}

/// How a line is stroked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stroke {
    /// Solid (measured values, in the paper's convention).
    Solid,
    /// Dashed (desired values, in the paper's convention).
    Dashed,
    /// One filled bar per point, from the bottom of the axis to y (histograms; the bar width is
    /// 90 % of the smallest x spacing).
    Bars,
}

/// An axis scale.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    /// Linear.
    Linear,
    /// Base-10 logarithmic (every value must be > 0).
    Log,
}

/// A fixed palette, chosen to stay distinguishable in print and for common colour blindness
/// (the Okabe-Ito colours).
pub const PALETTE: [(u8, u8, u8); 6] =
    [(0, 0, 0), (0, 114, 178), (213, 94, 0), (0, 158, 115), (204, 121, 167), (230, 159, 0)];

/// One line of a panel.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// Legend text.
    pub label: String,
    /// (x, y) points, in order of x. Non-finite points are skipped.
    pub points: Vec<(f64, f64)>,
    /// Solid or dashed.
    pub stroke: Stroke,
    /// Index into [`PALETTE`].
    pub color: usize,
}

impl Line {
    /// A line from x and y columns of equal length.
    pub fn new(label: &str, xs: &[f64], ys: &[f64], stroke: Stroke, color: usize) -> Self {
        Self { label: label.to_owned(), points: xs.iter().copied().zip(ys.iter().copied()).collect(), stroke, color }
    }
}

/// A vertical marker line with a label (e.g. "-3 dB at 26.1 Hz").
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Where, in x units.
    pub x: f64,
    /// Legend text.
    pub label: String,
    /// Index into [`PALETTE`].
    pub color: usize,
}

/// Where a panel's legend sits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Legend {
    /// Upper right corner (the default).
    UpperRight,
    /// Lower right corner.
    LowerRight,
    /// Upper left corner.
    UpperLeft,
    /// Lower left corner.
    LowerLeft,
}

/// One panel (a pair of axes).
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Caption above the panel.
    pub title: String,
    /// x axis label, with its unit.
    pub x_label: String,
    /// y axis label, with its unit.
    pub y_label: String,
    /// x axis scale.
    pub x_scale: Scale,
    /// y axis scale.
    pub y_scale: Scale,
    /// The lines.
    pub lines: Vec<Line>,
    /// Vertical markers.
    pub markers: Vec<Marker>,
    /// Fixed y range; `None` fits the data with a margin.
    pub y_range: Option<(f64, f64)>,
    /// Legend position.
    pub legend: Legend,
}

impl Panel {
    /// An empty linear panel.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.to_owned(),
            x_label: x_label.to_owned(),
            y_label: y_label.to_owned(),
            x_scale: Scale::Linear,
            y_scale: Scale::Linear,
            lines: Vec::new(),
            markers: Vec::new(),
            y_range: None,
            legend: Legend::UpperRight,
        }
    }

    /// Fix the y range.
    pub fn y_range(mut self, lo: f64, hi: f64) -> Self {
        self.y_range = Some((lo, hi));
        self
    }

    /// Place the legend.
    pub fn legend(mut self, at: Legend) -> Self {
        self.legend = at;
        self
    }

    /// Add a line.
    pub fn line(mut self, line: Line) -> Self {
        self.lines.push(line);
        self
    }

    /// Add a marker.
    pub fn marker(mut self, x: f64, label: &str, color: usize) -> Self {
        self.markers.push(Marker { x, label: label.to_owned(), color });
        self
    }

    /// Set the scales.
    pub fn scales(mut self, x: Scale, y: Scale) -> Self {
        self.x_scale = x;
        self.y_scale = y;
        self
    }

    /// The data range of the finite (and, on log axes, positive) points: ((x0, x1), (y0, y1)).
    pub fn data_range(&self) -> Option<((f64, f64), (f64, f64))> {
        let ok = |v: f64, s: Scale| v.is_finite() && (s == Scale::Linear || v > 0.0);
        let mut r: Option<((f64, f64), (f64, f64))> = None;
        for &(x, y) in self.lines.iter().flat_map(|l| l.points.iter()) {
            if !ok(x, self.x_scale) || !ok(y, self.y_scale) {
                continue;
            }
            r = Some(match r {
                None => ((x, x), (y, y)),
                Some(((x0, x1), (y0, y1))) => ((x0.min(x), x1.max(x)), (y0.min(y), y1.max(y))),
            });
        }
        r
    }
}

/// A figure: a title and panels stacked vertically.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Title across the top.
    pub title: String,
    /// Width [px].
    pub width: u32,
    /// Height of one panel [px].
    pub panel_height: u32,
    /// The panels, top to bottom.
    pub panels: Vec<Panel>,
}

impl Figure {
    /// A figure of the default size (900 px wide, 320 px per panel).
    pub fn new(title: &str, panels: Vec<Panel>) -> Self {
        Self { title: title.to_owned(), width: 900, panel_height: 320, panels }
    }

    /// Render to a PNG file.
    pub fn render_png(&self, path: &Path) -> Result<(), PlotError> {
        let invalid = |detail: String| PlotError::Invalid { figure: self.title.clone(), detail };
        if self.panels.is_empty() {
            return Err(invalid("no panels".to_owned()));
        }
        let mut ranges = Vec::new();
        for p in &self.panels {
            let r = p.data_range().ok_or_else(|| invalid(format!("panel {:?} has no drawable points", p.title)))?;
            ranges.push(r);
        }
        register_font();
        let draw_err = |e: String| PlotError::Draw { path: path.display().to_string(), detail: e };
        let title_h = 40;
        let (w, h) = (self.width, title_h + self.panel_height * self.panels.len() as u32);
        let mut rgb = vec![0u8; w as usize * h as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| draw_err(e.to_string()))?;
            let (top, body) = root.split_vertically(title_h);
            top.titled(&self.title, (FONT, 22)).map_err(|e| draw_err(e.to_string()))?;
            let areas = body.split_evenly((self.panels.len(), 1));
            for ((panel, area), ((x0, x1), (y0, y1))) in self.panels.iter().zip(areas.iter()).zip(ranges) {
                let (y0, y1) = panel.y_range.unwrap_or_else(|| pad(y0, y1, panel.y_scale));
                let (x0, x1) = if x1 > x0 { (x0, x1) } else { pad(x0, x1, panel.x_scale) };
                let res = match (panel.x_scale, panel.y_scale) {
                    (Scale::Linear, Scale::Linear) => draw_panel(area, panel, x0..x1, y0..y1),
                    (Scale::Log, Scale::Linear) => draw_panel(area, panel, (x0..x1).log_scale(), y0..y1),
                    (Scale::Linear, Scale::Log) => draw_panel(area, panel, x0..x1, (y0..y1).log_scale()),
                    (Scale::Log, Scale::Log) => draw_panel(area, panel, (x0..x1).log_scale(), (y0..y1).log_scale()),
                };
                res.map_err(draw_err)?;
            }
            root.present().map_err(|e| draw_err(e.to_string()))?;
        }
        write_png(path, &rgb, w, h).map_err(draw_err)
    }
}

/// Encode an RGB buffer as PNG: indexed colour when the figure has at most 256 colours (it usually
/// does: a white page, six line colours, greys and the anti-aliased text), which makes the file
/// about three times smaller than 24-bit RGB; RGB otherwise.
fn write_png(path: &Path, rgb: &[u8], w: u32, h: u32) -> Result<(), String> {
    use std::collections::HashMap;
    let file = std::fs::File::create(path).map_err(|e| e.to_string())?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_compression(png::Compression::Best);
    let mut palette: HashMap<[u8; 3], u8> = HashMap::new();
    let mut indexed = Vec::with_capacity(rgb.len() / 3);
    for px in rgb.chunks_exact(3) {
        let key = [px[0], px[1], px[2]];
        let next = palette.len();
        match palette.get(&key) {
            Some(&i) => indexed.push(i),
            None if next < 256 => {
                palette.insert(key, next as u8);
                indexed.push(next as u8);
            }
            None => {
                indexed.clear();
                break;
            }
        }
    }
    let data: &[u8] = if indexed.is_empty() {
        enc.set_color(png::ColorType::Rgb);
        rgb
    } else {
        let mut plte = vec![0u8; palette.len() * 3];
        for (c, &i) in &palette {
            plte[i as usize * 3..i as usize * 3 + 3].copy_from_slice(c);
        }
        enc.set_color(png::ColorType::Indexed);
        enc.set_palette(plte);
        &indexed
    };
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(|e| e.to_string())?;
    writer.write_image_data(data).map_err(|e| e.to_string())?;
    writer.finish().map_err(|e| e.to_string())
}

/// Widen a data range by 8 % (or around a single value) so lines do not sit on the frame.
fn pad(lo: f64, hi: f64, scale: Scale) -> (f64, f64) {
    match scale {
        Scale::Linear => {
            let span = hi - lo;
            if span > 0.0 {
                (lo - 0.08 * span, hi + 0.08 * span)
            } else {
                let m = lo.abs().max(1.0) * 0.1;
                (lo - m, hi + m)
            }
        }
        Scale::Log => {
            if hi > lo {
                (lo / 1.3, hi * 1.3)
            } else {
                (lo / 2.0, hi * 2.0)
            }
        }
    }
}

/// A dense solid line as what it looks like at the panel's resolution: where a pixel column holds
/// more than two points, its points become one vertical stroke from their minimum to their maximum.
/// The picture is the same band (it is what drawing every point would paint), without the moiré
/// of thousands of 1-px zigzags — and the PNG is several times smaller. Sparse lines are unchanged.
fn min_max_columns(
    points: impl Iterator<Item = (f64, f64)>,
    x: &std::ops::Range<f64>,
    log_x: bool,
    columns: u32,
) -> Vec<(f64, f64)> {
    let pts: Vec<(f64, f64)> = points.collect();
    let columns = columns.max(1) as usize;
    let map = |v: f64| if log_x { v.ln() } else { v };
    let (x0, span) = (map(x.start), map(x.end) - map(x.start));
    if pts.len() <= 2 * columns || !(span > 0.0 && span.is_finite()) {
        return pts;
    }
    let col = |px: f64| (((map(px) - x0) / span * columns as f64) as isize).clamp(0, columns as isize - 1);
    let mut out = Vec::with_capacity(4 * columns);
    let mut i = 0;
    while i < pts.len() {
        let c = col(pts[i].0);
        let (mut lo, mut hi) = (pts[i], pts[i]);
        let first = pts[i];
        let mut last = pts[i];
        while i < pts.len() && col(pts[i].0) == c {
            let p = pts[i];
            if p.1 < lo.1 {
                lo = p;
            }
            if p.1 > hi.1 {
                hi = p;
            }
            last = p;
            i += 1;
        }
        // first, min, max, last in time order: joins to the neighbouring columns stay right.
        let (a, b) = if lo.0 <= hi.0 { (lo, hi) } else { (hi, lo) };
        for p in [first, a, b, last] {
            if out.last() != Some(&p) {
                out.push(p);
            }
        }
    }
    out
}

/// A tick label: at most 4 significant digits, no trailing zeros ("0.1", "20", "-2.5", "1000").
fn tick(v: f64) -> String {
    if v == 0.0 {
        return "0".to_owned();
    }
    let digits = (3 - v.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.digits$}");
    let s = if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_owned() } else { s };
    if s == "-0" { "0".to_owned() } else { s }
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded font is a known-good TTF; failing to parse it is a build defect.
        if plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_err() {
            panic!("the embedded DejaVu Sans does not parse");
        }
    });
}

fn rgb(i: usize) -> RGBColor {
    let (r, g, b) = PALETTE[i % PALETTE.len()];
    RGBColor(r, g, b)
}

fn draw_panel<XR, YR>(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    panel: &Panel,
    x: XR,
    y: YR,
) -> Result<(), String>
where
    XR: AsRangedCoord<Value = f64>,
    YR: AsRangedCoord<Value = f64>,
    XR::CoordDescType: ValueFormatter<f64>,
    YR::CoordDescType: ValueFormatter<f64>,
{
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FONT, 17))
        .margin(10)
        .margin_right(30)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x, y)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .light_line_style(RGBColor(235, 235, 235))
        .x_label_formatter(&|v: &f64| tick(*v))
        .y_label_formatter(&|v: &f64| tick(*v))
        .draw()
        .map_err(|e| e.to_string())?;
    let y_span = chart.y_range();
    let log_x = panel.x_scale == Scale::Log;
    for m in &panel.markers {
        let color = rgb(m.color);
        let style = ShapeStyle::from(color).stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new(vec![(m.x, y_span.start), (m.x, y_span.end)], 3, 4, style))
            .map_err(|e| e.to_string())?
            .label(&m.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    for line in &panel.lines {
        let color = rgb(line.color);
        let finite = line.points.iter().copied().filter(|(a, b)| a.is_finite() && b.is_finite());
        let pts: Vec<(f64, f64)> = match line.stroke {
            Stroke::Solid => min_max_columns(finite, &chart.x_range(), log_x, area.dim_in_pixel().0),
            Stroke::Dashed | Stroke::Bars => finite.collect(),
        };
        let style = ShapeStyle::from(color).stroke_width(2);
        let anno = match line.stroke {
            Stroke::Solid => chart.draw_series(LineSeries::new(pts, style)).map_err(|e| e.to_string())?,
            Stroke::Dashed => chart.draw_series(DashedLineSeries::new(pts, 8, 5, style)).map_err(|e| e.to_string())?,
            Stroke::Bars => {
                let spacing =
                    pts.windows(2).map(|w| (w[1].0 - w[0].0).abs()).filter(|d| *d > 0.0).fold(f64::INFINITY, f64::min);
                let half = if spacing.is_finite() { 0.45 * spacing } else { 0.0 };
                let bottom = y_span.start;
                let fill = color.filled();
                chart
                    .draw_series(
                        pts.iter().map(move |&(x, y)| Rectangle::new([(x - half, bottom), (x + half, y)], fill)),
                    )
                    .map_err(|e| e.to_string())?
            }
        };
        let dashed = line.stroke == Stroke::Dashed;
        anno.label(&line.label).legend(move |(x, y)| {
            let end = if dashed { x + 8 } else { x + 20 };
            PathElement::new(vec![(x, y), (end, y)], ShapeStyle::from(color).stroke_width(2))
        });
    }
    chart
        .configure_series_labels()
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .position(match panel.legend {
            Legend::UpperRight => SeriesLabelPosition::UpperRight,
            Legend::LowerRight => SeriesLabelPosition::LowerRight,
            Legend::UpperLeft => SeriesLabelPosition::UpperLeft,
            Legend::LowerLeft => SeriesLabelPosition::LowerLeft,
        })
        .draw()
        .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png_size(path: &Path) -> (u32, u32) {
        let b = std::fs::read(path).unwrap();
        assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
        let w = u32::from_be_bytes(b[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(b[20..24].try_into().unwrap());
        (w, h)
    }

    #[test]
    fn renders_a_png_of_the_described_size_with_text() {
        let dir = std::env::temp_dir().join(format!("fj_plots_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let xs: Vec<f64> = (0..500).map(|i| i as f64 * 0.01).collect();
        let ys: Vec<f64> = xs.iter().map(|x| x.sin()).collect();
        let f = Figure::new(
            "test",
            vec![
                Panel::new("a", "t [s]", "y").line(Line::new("sin", &xs, &ys, Stroke::Solid, 1)).marker(1.0, "m", 2),
                Panel::new("b", "f [Hz]", "|y|").scales(Scale::Log, Scale::Log).line(Line::new(
                    "x^2",
                    &xs[1..],
                    &xs[1..].iter().map(|x| x * x).collect::<Vec<_>>(),
                    Stroke::Dashed,
                    0,
                )),
            ],
        );
        let path = dir.join("t.png");
        f.render_png(&path).unwrap();
        assert_eq!(png_size(&path), (900, 40 + 2 * 320));
        // Without text the PNG would compress to a few kB; glyphs and lines make it larger.
        assert!(std::fs::metadata(&path).unwrap().len() > 10_000);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn tick_labels_are_short() {
        for (v, t) in [
            (0.1, "0.1"),
            (1.0, "1"),
            (1000.0, "1000"),
            (-20.0, "-20"),
            (2.5, "2.5"),
            (0.0, "0"),
            (-1e-9, "-0.000000001"),
        ] {
            assert_eq!(tick(v), t, "{v}");
        }
        assert_eq!(tick(1.0 / 3.0), "0.3333");
    }

    #[test]
    fn refuses_an_empty_or_undrawable_figure() {
        let path = std::env::temp_dir().join("fj_never_written.png");
        assert!(matches!(Figure::new("e", vec![]).render_png(&path), Err(PlotError::Invalid { .. })));
        let p = Panel::new("nan", "x", "y").line(Line::new("n", &[f64::NAN], &[1.0], Stroke::Solid, 0));
        let err = Figure::new("e", vec![p]).render_png(&path).unwrap_err();
        assert!(err.to_string().contains("no drawable points"), "{err}");
        // A log axis cannot show values <= 0.
        let p = Panel::new("log", "x", "y").scales(Scale::Log, Scale::Linear).line(Line::new(
            "neg",
            &[-1.0, 0.0],
            &[1.0, 2.0],
            Stroke::Solid,
            0,
        ));
        assert!(Figure::new("e", vec![p]).render_png(&path).is_err());
        assert!(!path.exists());
    }
}
