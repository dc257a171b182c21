//! Pictures of a campaign, each drawn once into SVG and once into a PNG, with `plotters`.
//!
//! A picture is a value ([`HeatMap`], [`Lines`], [`StackedBars`]) that draws itself onto
//! any plotters backend ([`Figure`]); [`render`] draws it into an SVG string and into an RGB
//! buffer that the `png` crate encodes. Text is laid out with `ab_glyph` from a TrueType file
//! read at run time: `FRICTIOND_FONT` if set, else DejaVu Sans
//! (`/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf`, Debian's `fonts-dejavu-core`). No
//! fontconfig or freetype is involved; without the font file the pictures fail with an error
//! that names it.

use std::sync::OnceLock;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::ErrorBar;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::CampaignError;

/// The default font file.
pub const DEFAULT_FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// A picture in both formats.
#[derive(Debug, Clone)]
pub struct Picture {
    /// File stem, e.g. `heatmap-full-90C`.
    pub name: String,
    pub title: String,
    pub svg: String,
    pub png: Vec<u8>,
}

/// Something that draws itself onto a drawing area.
pub trait Figure {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>;
    fn title(&self) -> &str;
}

fn font_registered() -> Result<(), String> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let path = std::env::var("FRICTIOND_FONT").unwrap_or_else(|_| DEFAULT_FONT.to_string());
        let bytes = std::fs::read(&path)
            .map_err(|e| format!("{path}: cannot read the font ({e}); set FRICTIOND_FONT to a .ttf file (Debian: fonts-dejavu-core)"))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{path}: not a TrueType font"))
    })
    .clone()
}

/// Draws `fig` as SVG and as PNG of `size` pixels.
pub fn render(name: &str, fig: &impl Figure, size: (u32, u32)) -> Result<Picture, CampaignError> {
    let err = |message: String| CampaignError::Plot {
        name: name.to_string(),
        message,
    };
    font_registered().map_err(err)?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        fig.draw(&root).map_err(err)?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    let mut rgb = vec![255u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        fig.draw(&root).map_err(err)?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    let mut png_bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png_bytes, size.0, size.1);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(|e| err(e.to_string()))?;
        w.write_image_data(&rgb).map_err(|e| err(e.to_string()))?;
    }
    Ok(Picture {
        name: name.to_string(),
        title: fig.title().to_string(),
        svg,
        png: png_bytes,
    })
}

/// Writes `NAME.svg` and `NAME.png` into `dir`; returns the paths.
pub fn write_picture(
    p: &Picture,
    dir: &std::path::Path,
) -> Result<Vec<std::path::PathBuf>, CampaignError> {
    let svg = dir.join(format!("{}.svg", p.name));
    let png = dir.join(format!("{}.png", p.name));
    super::write_file(&svg, p.svg.as_bytes())?;
    super::write_file(&png, &p.png)?;
    Ok(vec![svg, png])
}

/// A tick label with as many decimals as the axis span needs.
pub fn tick(v: f64, span: f64) -> String {
    let d = if span > 0.0 && span.is_finite() {
        (1.0 - span.log10().floor()).clamp(0.0, 4.0) as usize
    } else {
        2
    };
    format!("{v:.d$}")
}

/// A titled chart over `x` and `y` with its mesh, ticks and axis descriptions drawn: the
/// frame of the line and bar pictures.
/// The series legend in the upper left corner, on a translucent white box.
fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(e2s)?;
    Ok(())
}

fn frame<'a, DB: DrawingBackend>(
    root: &'a DrawingArea<DB, Shift>,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> Result<ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>, String> {
    let (xs, ys) = (x.end - x.start, y.end - y.start);
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(50)
        .y_label_area_size(75)
        .build_cartesian_2d(x, y)
        .map_err(e2s)?;
    chart
        .configure_mesh()
        .x_label_formatter(&|v| tick(*v, xs))
        .y_label_formatter(&|v| tick(*v, ys))
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(e2s)?;
    Ok(chart)
}

fn e2s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Distinct, print-friendly line colours.
pub const COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(127, 127, 127),
];

pub fn colour(i: usize) -> RGBColor {
    COLOURS[i % COLOURS.len()]
}

/// A viridis-like colour scale, t in [0, 1].
pub fn scale(t: f64) -> RGBColor {
    const A: [(f64, [f64; 3]); 5] = [
        (0.0, [68.0, 1.0, 84.0]),
        (0.25, [59.0, 82.0, 139.0]),
        (0.5, [33.0, 145.0, 140.0]),
        (0.75, [94.0, 201.0, 98.0]),
        (1.0, [253.0, 231.0, 37.0]),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let i = A.iter().rposition(|(x, _)| *x <= t).unwrap_or(0).min(3);
    let (x0, c0) = A[i];
    let (x1, c1) = A[i + 1];
    let f = (t - x0) / (x1 - x0);
    let c = |k: usize| (c0[k] + f * (c1[k] - c0[k])).round() as u8;
    RGBColor(c(0), c(1), c(2))
}

/// A padded range over `v` (finite values only); a single value gets ±`pad_single`.
pub fn range(v: impl IntoIterator<Item = f64>, pad_single: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in v.into_iter().filter(|x| x.is_finite()) {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        let p = pad_single.max(hi.abs() * 0.05).max(1e-9);
        return (lo - p, hi + p);
    }
    let p = 0.06 * (hi - lo);
    (lo - p, hi + p)
}

/// Cell edges around sorted levels: half-way between neighbours, half a step beyond the ends
/// (`single` either side when there is one level).
fn edges(levels: &[f64], single: f64) -> Vec<(f64, f64)> {
    let n = levels.len();
    (0..n)
        .map(|i| {
            let left = if i > 0 {
                (levels[i - 1] + levels[i]) / 2.0
            } else if n > 1 {
                levels[0] - (levels[1] - levels[0]) / 2.0
            } else {
                levels[0] - single
            };
            let right = if i + 1 < n {
                (levels[i] + levels[i + 1]) / 2.0
            } else if n > 1 {
                levels[n - 1] + (levels[n - 1] - levels[n - 2]) / 2.0
            } else {
                levels[0] + single
            };
            (left, right)
        })
        .collect()
}

/// FMEP (or any value) over two axes of levels, one coloured cell per bin with its value.
#[derive(Debug, Clone)]
pub struct HeatMap {
    pub title: String,
    pub x_desc: String,
    pub y_desc: String,
    pub value_desc: String,
    /// Sorted levels.
    pub x_levels: Vec<f64>,
    pub y_levels: Vec<f64>,
    /// (x index, y index, value)
    pub cells: Vec<(usize, usize, f64)>,
}

impl Figure for HeatMap {
    fn title(&self) -> &str {
        &self.title
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(e2s)?;
        let (w, _) = root.dim_in_pixel();
        let (main, bar) = root.split_horizontally(w.saturating_sub(150));
        let xe = edges(&self.x_levels, 100.0);
        let ye = edges(&self.y_levels, 5.0);
        let x_r = (
            xe.first().map_or(0.0, |e| e.0),
            xe.last().map_or(1.0, |e| e.1),
        );
        let y_r = (
            ye.first().map_or(0.0, |e| e.0),
            ye.last().map_or(1.0, |e| e.1),
        );
        let (vmin, vmax) = range(self.cells.iter().map(|c| c.2), 0.05);
        let mut chart = ChartBuilder::on(&main)
            .caption(&self.title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(x_r.0..x_r.1, y_r.0..y_r.1)
            .map_err(e2s)?;
        let (xs, ys) = (x_r.1 - x_r.0, y_r.1 - y_r.0);
        chart
            .configure_mesh()
            .disable_mesh()
            .x_label_formatter(&|v| tick(*v, xs))
            .y_label_formatter(&|v| tick(*v, ys))
            .x_desc(&self.x_desc)
            .y_desc(&self.y_desc)
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .draw()
            .map_err(e2s)?;
        for &(i, j, v) in &self.cells {
            let (Some(&(x0, x1)), Some(&(y0, y1))) = (xe.get(i), ye.get(j)) else {
                continue;
            };
            let t = (v - vmin) / (vmax - vmin);
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x0, y0), (x1, y1)],
                    scale(t).filled(),
                )))
                .map_err(e2s)?;
            let ink = if t > 0.6 { BLACK } else { WHITE };
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("{v:.3}"),
                    ((x0 + x1) / 2.0, (y0 + y1) / 2.0),
                    ("sans-serif", 15)
                        .into_font()
                        .color(&ink)
                        .pos(Pos::new(HPos::Center, VPos::Center)),
                )))
                .map_err(e2s)?;
        }
        // The colour bar.
        let mut cb = ChartBuilder::on(&bar)
            .margin_top(50)
            .margin_bottom(62)
            .margin_right(10)
            .y_label_area_size(85)
            .build_cartesian_2d(0.0..1.0, vmin..vmax)
            .map_err(e2s)?;
        let vs = vmax - vmin;
        cb.configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .y_label_formatter(&|v| tick(*v, vs))
            .y_desc(&self.value_desc)
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .draw()
            .map_err(e2s)?;
        let steps = 64;
        cb.draw_series((0..steps).map(|k| {
            let a = vmin + (vmax - vmin) * k as f64 / steps as f64;
            let b = vmin + (vmax - vmin) * (k + 1) as f64 / steps as f64;
            Rectangle::new(
                [(0.0, a), (1.0, b)],
                scale(k as f64 / steps as f64).filled(),
            )
        }))
        .map_err(e2s)?;
        Ok(())
    }
}

/// One line: points (x, y, expanded uncertainty or 0).
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64, f64)>,
    /// Draw a marker at every point (and error bars where the uncertainty is > 0).
    pub markers: bool,
}

/// Lines over one x axis, with optional 95 % / k = 2 error bars.
#[derive(Debug, Clone)]
pub struct Lines {
    pub title: String,
    pub x_desc: String,
    pub y_desc: String,
    pub series: Vec<Series>,
}

impl Figure for Lines {
    fn title(&self) -> &str {
        &self.title
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(e2s)?;
        let all = || self.series.iter().flat_map(|s| s.points.iter());
        let (x0, x1) = range(all().map(|p| p.0), 100.0);
        let (y0, y1) = range(
            all().flat_map(|p| [p.1 - p.2.max(0.0), p.1 + p.2.max(0.0)]),
            0.05,
        );
        let mut chart = frame(
            root,
            &self.title,
            &self.x_desc,
            &self.y_desc,
            x0..x1,
            y0..y1,
        )?;
        for (i, s) in self.series.iter().enumerate() {
            let c = colour(i);
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .filter(|p| p.1.is_finite())
                .map(|p| (p.0, p.1))
                .collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
                .map_err(e2s)?
                .label(&s.label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 22, y)], c.stroke_width(3))
                });
            if s.markers {
                chart
                    .draw_series(pts.iter().map(|&(x, y)| Circle::new((x, y), 4, c.filled())))
                    .map_err(e2s)?;
                chart
                    .draw_series(
                        s.points
                            .iter()
                            .filter(|p| p.1.is_finite() && p.2 > 0.0)
                            .map(|&(x, y, u)| {
                                ErrorBar::new_vertical(x, y - u, y, y + u, c.stroke_width(2), 10)
                            }),
                    )
                    .map_err(e2s)?;
            }
        }
        if self.series.len() > 1 || self.series.iter().any(|s| !s.label.is_empty()) {
            legend(&mut chart)?;
        }
        Ok(())
    }
}

/// Stacked bars over a numeric x (one bar per x), with a total marker and its error bar.
#[derive(Debug, Clone)]
pub struct StackedBars {
    pub title: String,
    pub x_desc: String,
    pub y_desc: String,
    pub x: Vec<f64>,
    /// (component name, value at each x)
    pub components: Vec<(String, Vec<f64>)>,
    /// The measured total at each x with its expanded uncertainty.
    pub total: Option<(String, Vec<(f64, f64)>)>,
}

impl Figure for StackedBars {
    fn title(&self) -> &str {
        &self.title
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(e2s)?;
        let mut xs = self.x.clone();
        xs.sort_by(f64::total_cmp);
        let step = xs
            .windows(2)
            .map(|w| w[1] - w[0])
            .filter(|d| *d > 0.0)
            .fold(f64::INFINITY, f64::min);
        let half = if step.is_finite() { 0.3 * step } else { 150.0 };
        let (mut lo, mut hi) = (0.0f64, 0.0f64);
        for k in 0..self.x.len() {
            let (mut pos, mut neg) = (0.0, 0.0);
            for (_, v) in &self.components {
                let v = v.get(k).copied().unwrap_or(0.0);
                if v >= 0.0 {
                    pos += v
                } else {
                    neg += v
                }
            }
            hi = hi.max(pos);
            lo = lo.min(neg);
            if let Some((_, t)) = &self.total {
                if let Some(&(v, u)) = t.get(k) {
                    hi = hi.max(v + u);
                    lo = lo.min(v - u);
                }
            }
        }
        let pad = 0.12 * (hi - lo).max(1e-6);
        let x_min = xs.first().copied().unwrap_or(0.0) - 2.0 * half;
        let x_max = xs.last().copied().unwrap_or(1.0) + 2.0 * half;
        let (y_lo, y_hi) = (lo - pad.min(lo.abs() + pad), hi + 2.0 * pad);
        let mut chart = frame(
            root,
            &self.title,
            &self.x_desc,
            &self.y_desc,
            x_min..x_max,
            y_lo..y_hi,
        )?;
        let mut pos = vec![0.0; self.x.len()];
        let mut neg = vec![0.0; self.x.len()];
        for (ci, (name, vals)) in self.components.iter().enumerate() {
            let c = colour(ci);
            let bars: Vec<Rectangle<(f64, f64)>> = self
                .x
                .iter()
                .enumerate()
                .map(|(k, &x)| {
                    let v = vals.get(k).copied().unwrap_or(0.0);
                    let (a, b) = if v >= 0.0 {
                        let a = pos[k];
                        pos[k] += v;
                        (a, pos[k])
                    } else {
                        let a = neg[k];
                        neg[k] += v;
                        (neg[k], a)
                    };
                    Rectangle::new([(x - half, a), (x + half, b)], c.mix(0.85).filled())
                })
                .collect();
            chart
                .draw_series(bars)
                .map_err(e2s)?
                .label(name)
                .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 16, y + 6)], c.filled()));
        }
        if let Some((name, t)) = &self.total {
            chart
                .draw_series(self.x.iter().zip(t).map(|(&x, &(v, u))| {
                    ErrorBar::new_vertical(x, v - u, v, v + u, BLACK.stroke_width(2), 12)
                }))
                .map_err(e2s)?
                .label(name)
                .legend(|(x, y)| Circle::new((x + 8, y), 4, BLACK.filled()));
            chart
                .draw_series(
                    self.x
                        .iter()
                        .zip(t)
                        .map(|(&x, &(v, _))| Circle::new((x, v), 4, BLACK.filled())),
                )
                .map_err(e2s)?;
        }
        legend(&mut chart)?;
        Ok(())
    }
}

/// A file-name-safe form of a stage name or level.
pub fn slug(s: &str) -> String {
    let s: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() {
        "unstaged".into()
    } else {
        s
    }
}

fn level(x: f64) -> String {
    let s = format!("{x:.1}");
    s.strip_suffix(".0").map(str::to_string).unwrap_or(s)
}

fn stage_title(s: &str) -> String {
    if s.is_empty() {
        "no stage".into()
    } else {
        format!("stage {s}")
    }
}

/// The map's pictures: per stage and oil temperature a heat map of FMEP over speed x pmax,
/// and per stage FMEP over speed, one line per oil temperature and pmax, with error bars of
/// the expanded (k = 2) uncertainty.
/// Named figures, the name being the file stem.
pub type Named<F> = Vec<(String, F)>;

pub fn map_figures(rows: &[super::map::MapRow]) -> (Named<HeatMap>, Named<Lines>) {
    use super::map::{levels, same, stages};
    let mut heat = Vec::new();
    let mut lines = Vec::new();
    for stage in stages(rows) {
        let sr: Vec<&super::map::MapRow> = rows.iter().filter(|r| r.stage == stage).collect();
        let owned: Vec<super::map::MapRow> = sr.iter().map(|r| (*r).clone()).collect();
        let mut series = Vec::new();
        for t in levels(&owned, |r| r.temperature_c) {
            let tr: Vec<super::map::MapRow> = owned
                .iter()
                .filter(|r| same(r.temperature_c, t))
                .cloned()
                .collect();
            let xs = levels(&tr, |r| r.speed_rpm);
            let ys = levels(&tr, |r| r.load_bar);
            let cells = tr
                .iter()
                .filter_map(|r| {
                    let i = xs.iter().position(|x| same(*x, r.speed_rpm))?;
                    let j = ys.iter().position(|y| same(*y, r.load_bar))?;
                    Some((i, j, r.fmep_bar))
                })
                .collect();
            heat.push((
                format!("heatmap-{}-{}C", slug(&stage), level(t)),
                HeatMap {
                    title: format!("FMEP, {}, oil {} °C", stage_title(&stage), level(t)),
                    x_desc: "speed (rpm)".into(),
                    y_desc: "peak cylinder pressure pmax (bar)".into(),
                    value_desc: "FMEP (bar)".into(),
                    x_levels: xs,
                    y_levels: ys.clone(),
                    cells,
                },
            ));
            for l in ys {
                let mut pts: Vec<(f64, f64, f64)> = tr
                    .iter()
                    .filter(|r| same(r.load_bar, l))
                    .map(|r| (r.speed_rpm, r.fmep_bar, r.fmep_u_bar))
                    .collect();
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                series.push(Series {
                    label: format!("oil {} °C, pmax {} bar", level(t), level(l)),
                    points: pts,
                    markers: true,
                });
            }
        }
        lines.push((
            format!("fmep-speed-{}", slug(&stage)),
            Lines {
                title: format!(
                    "FMEP over speed, {} (error bars: U, k = 2)",
                    stage_title(&stage)
                ),
                x_desc: "speed (rpm)".into(),
                y_desc: "FMEP (bar)".into(),
                series,
            },
        ));
    }
    (heat, lines)
}

/// The map's pictures rendered (heat maps 900 x 640, lines 960 x 640).
pub fn map_pictures(rows: &[super::map::MapRow]) -> Result<Vec<Picture>, CampaignError> {
    let (heat, lines) = map_figures(rows);
    let mut out = Vec::new();
    for (name, f) in &heat {
        out.push(render(name, f, (900, 640))?);
    }
    for (name, f) in &lines {
        out.push(render(name, f, (960, 640))?);
    }
    Ok(out)
}

/// The breakdown's pictures: per oil temperature and pmax, stacked bars of bearings, valve
/// train and piston group over speed with the measured full-engine FMEP and its U on top, and
/// the same components as lines with their error bars.
pub fn breakdown_pictures(b: &super::breakdown::Breakdown) -> Result<Vec<Picture>, CampaignError> {
    use super::map::same;
    let mut groups: Vec<(f64, f64)> = Vec::new();
    for r in &b.rows {
        if !groups
            .iter()
            .any(|(t, p)| same(*t, r.oil_temperature_c) && same(*p, r.pmax_bar))
        {
            groups.push((r.oil_temperature_c, r.pmax_bar));
        }
    }
    groups.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut out = Vec::new();
    for (t, p) in groups {
        let mut rows: Vec<&super::breakdown::BreakdownRow> = b
            .rows
            .iter()
            .filter(|r| same(r.oil_temperature_c, t) && same(r.pmax_bar, p))
            .collect();
        rows.sort_by(|a, b| a.speed_rpm.total_cmp(&b.speed_rpm));
        let x: Vec<f64> = rows.iter().map(|r| r.speed_rpm).collect();
        let what = format!("oil {} °C, pmax {} bar", level(t), level(p));
        let bars = StackedBars {
            title: format!("Friction breakdown, {what}"),
            x_desc: "speed (rpm)".into(),
            y_desc: "FMEP (bar)".into(),
            x: x.clone(),
            components: vec![
                (
                    "crankshaft bearings (simulated)".into(),
                    rows.iter().map(|r| r.bearing_full.value).collect(),
                ),
                (
                    "valve train".into(),
                    rows.iter().map(|r| r.valve_train.value).collect(),
                ),
                (
                    "piston group".into(),
                    rows.iter().map(|r| r.piston_group.value).collect(),
                ),
            ],
            total: Some((
                "measured FMEP, full engine (U, k = 2)".into(),
                rows.iter()
                    .map(|r| (r.fmep_full.value, r.fmep_full.u))
                    .collect(),
            )),
        };
        let name = format!("{}C-{}bar", level(t), level(p));
        out.push(render(
            &format!("breakdown-bars-{name}"),
            &bars,
            (960, 640),
        )?);
        let comp =
            |label: &str,
             f: &dyn Fn(&super::breakdown::BreakdownRow) -> super::breakdown::ValueU| {
                Series {
                    label: label.into(),
                    points: rows
                        .iter()
                        .map(|r| {
                            let v = f(r);
                            (r.speed_rpm, v.value, v.u)
                        })
                        .collect(),
                    markers: true,
                }
            };
        let lines = Lines {
            title: format!("Friction components over speed, {what} (U, k = 2)"),
            x_desc: "speed (rpm)".into(),
            y_desc: "FMEP (bar)".into(),
            series: vec![
                // The components in the bars' colours, the measured total after them.
                comp("crankshaft bearings (simulated)", &|r| r.bearing_full),
                comp("valve train", &|r| r.valve_train),
                comp("piston group", &|r| r.piston_group),
                comp("full engine (measured)", &|r| r.fmep_full),
            ],
        };
        out.push(render(
            &format!("breakdown-lines-{name}"),
            &lines,
            (960, 640),
        )?);
    }
    Ok(out)
}
