//! What every study writes: CSV tables, PNG plots (800 x 600, labelled axes with units and a
//! legend) and a short summary.md.

use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Size of every plot, pixels.
pub const PLOT_SIZE: (u32, u32) = (800, 600);

/// The embedded font (DejaVu Sans, assets/DejaVuSans-LICENSE.txt), registered once.
fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let font: &'static [u8] = include_bytes!("../../../assets/DejaVuSans.ttf");
        if plotters::style::register_font("sans-serif", FontStyle::Normal, font).is_err() {
            panic!("the embedded DejaVu Sans does not parse");
        }
    });
}

/// Why a study could not write its outputs.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {detail}")]
pub struct OutputError {
    pub path: PathBuf,
    pub detail: String,
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> OutputError {
    OutputError {
        path: path.to_owned(),
        detail: e.to_string(),
    }
}

/// A CSV table: a header and rows of cells.
pub struct Csv {
    pub header: Vec<&'static str>,
    pub rows: Vec<Vec<String>>,
}

impl Csv {
    pub fn new(header: &[&'static str]) -> Csv {
        Csv {
            header: header.to_vec(),
            rows: Vec::new(),
        }
    }

    pub fn push(&mut self, row: Vec<String>) {
        debug_assert_eq!(row.len(), self.header.len());
        self.rows.push(row);
    }

    /// Write the table (cells quoted where they need it, by the `csv` crate).
    pub fn write(&self, path: &Path) -> Result<(), OutputError> {
        let mut w = csv::Writer::from_path(path).map_err(|e| io_err(path, e))?;
        w.write_record(&self.header).map_err(|e| io_err(path, e))?;
        for r in &self.rows {
            w.write_record(r).map_err(|e| io_err(path, e))?;
        }
        w.flush().map_err(|e| io_err(path, e))
    }
}

/// Format a number for a CSV cell (NaN stays "NaN").
pub fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.6e}")
    } else {
        "NaN".into()
    }
}

/// One series of a line plot.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    /// Dashed-looking thin line (e.g. a bound) instead of a marked line.
    pub bound: bool,
}

/// Series colours (matplotlib's tab10); past ten, the marker changes (see [`marker`]), so
/// every series differs from every other in colour or marker.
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

/// Series `k`'s colour.
fn colour(k: usize) -> RGBColor {
    PALETTE[k % PALETTE.len()]
}

/// Series `k`'s markers at `pts`: circles, triangles, squares or crosses, by `k / 10`.
fn draw_markers(chart: &mut Chart, k: usize, pts: &[(f64, f64)]) -> Result<(), String> {
    let c = colour(k);
    let e = |e: plotters::drawing::DrawingAreaErrorKind<_>| e.to_string();
    let p = pts.iter().copied();
    match (k / PALETTE.len()) % 4 {
        0 => chart
            .draw_series(p.map(|p| Circle::new(p, 3, c.filled())))
            .map(|_| ()),
        1 => chart
            .draw_series(p.map(|p| TriangleMarker::new(p, 4, c.filled())))
            .map(|_| ()),
        2 => chart
            .draw_series(
                p.map(|p| EmptyElement::at(p) + Rectangle::new([(-3, -3), (3, 3)], c.filled())),
            )
            .map(|_| ()),
        _ => chart
            .draw_series(p.map(|p| Cross::new(p, 4, c.stroke_width(2))))
            .map(|_| ()),
    }
    .map_err(e)
}

/// Series `k`'s marker in the legend panel at `at` (pixels).
fn legend_marker(panel: &Area, k: usize, at: (i32, i32)) -> Result<(), String> {
    let c = colour(k);
    let e = |e: plotters::drawing::DrawingAreaErrorKind<_>| e.to_string();
    match (k / PALETTE.len()) % 4 {
        0 => panel.draw(&Circle::new(at, 3, c.filled())),
        1 => panel.draw(&TriangleMarker::new(at, 4, c.filled())),
        2 => panel.draw(&Rectangle::new(
            [(at.0 - 3, at.1 - 3), (at.0 + 3, at.1 + 3)],
            c.filled(),
        )),
        _ => panel.draw(&Cross::new(at, 4, c.stroke_width(2))),
    }
    .map_err(e)
}

/// A tick label: integers without a decimal point ("50", not "50.0"), small and large
/// magnitudes in exponent form, the rest with the digits they need.
fn tick(v: &f64) -> String {
    let v = *v;
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e6).contains(&a) {
        return format!("{v:.1e}");
    }
    if (v - v.round()).abs() < 1e-9 * a.max(1.0) {
        return format!("{}", v.round() as i64);
    }
    let s = format!("{v:.4}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// Height of the legend panel under the chart for `n` entries in two columns, pixels.
fn legend_height(n: usize) -> u32 {
    if n == 0 {
        0
    } else {
        12 + 18 * n.div_ceil(2) as u32
    }
}

/// An entry of the legend panel: its label, colour, and whether it is a line with markers
/// (series `k`'s marker), a thin line (a bound) or a filled box.
struct Entry {
    label: String,
    k: usize,
    kind: EntryKind,
}

#[derive(Clone, Copy, PartialEq)]
enum EntryKind {
    Marked,
    Thin,
    Filled,
}

/// The legend in its own panel under the chart, never over the data: two columns of
/// entries, each its sample (line, marker or box) and its label.
fn draw_legend(panel: &Area, entries: &[Entry]) -> Result<(), String> {
    let e = |e: plotters::drawing::DrawingAreaErrorKind<_>| e.to_string();
    let (w, _) = panel.dim_in_pixel();
    let col_w = (w as i32 - 40) / 2;
    for (i, entry) in entries.iter().enumerate() {
        let x = 30 + (i % 2) as i32 * col_w;
        let y = 12 + (i / 2) as i32 * 18;
        let c = colour(entry.k);
        match entry.kind {
            EntryKind::Filled => panel
                .draw(&Rectangle::new(
                    [(x, y - 5), (x + 22, y + 5)],
                    c.mix(0.5).filled(),
                ))
                .map_err(e)?,
            kind => {
                let width = if kind == EntryKind::Thin { 1 } else { 2 };
                panel
                    .draw(&PathElement::new(
                        vec![(x, y), (x + 22, y)],
                        c.stroke_width(width),
                    ))
                    .map_err(e)?;
                if kind == EntryKind::Marked {
                    legend_marker(panel, entry.k, (x + 11, y))?;
                }
            }
        }
        panel
            .draw(&Text::new(
                entry.label.clone(),
                (x + 30, y - 7),
                ("sans-serif", 13).into_font(),
            ))
            .map_err(e)?;
    }
    Ok(())
}

fn save_png(path: &Path, buf: &[u8]) -> Result<(), OutputError> {
    image::save_buffer_with_format(
        path,
        buf,
        PLOT_SIZE.0,
        PLOT_SIZE.1,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .map_err(|e| io_err(path, e))
}

/// Finite range of values with a margin; a degenerate range is widened.
fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 * (1.0 + lo.abs()) {
        return (lo - 0.5 - lo.abs() * 0.1, hi + 0.5 + hi.abs() * 0.1);
    }
    let m = 0.05 * (hi - lo);
    (lo - m, hi + m)
}

/// The plot's drawing area, ready for a chart.
type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
/// A chart on it with f64 axes.
type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// Draw into a white 800 x 600 buffer with `draw`, then save it as PNG at `path`.
fn render(path: &Path, draw: impl FnOnce(&Area) -> Result<(), String>) -> Result<(), OutputError> {
    register_font();
    let mut buf = vec![255u8; (PLOT_SIZE.0 * PLOT_SIZE.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, PLOT_SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| io_err(path, e))?;
        draw(&root).map_err(|e| io_err(path, e))?;
        root.present().map_err(|e| io_err(path, e))?;
    }
    save_png(path, &buf)
}

/// Titled axes with unit labels over the ranges `xr` and `yr`.
fn axes<'a, 'b>(
    root: &'a Area<'b>,
    title: &str,
    xr: (f64, f64),
    yr: (f64, f64),
    x_label: &str,
    y_label: &str,
) -> Result<Chart<'a, 'b>, String> {
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(chart)
}

/// A line plot of `series` with titled, unit-labelled axes and a legend under it.
pub fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), OutputError> {
    render(path, |root| {
        let xr = range(series.iter().flat_map(|s| s.points.iter().map(|p| p.0)));
        let yr = range(series.iter().flat_map(|s| s.points.iter().map(|p| p.1)));
        // Unlabelled series (the eye diagram's traces after the first) have no entry.
        let labelled = series.iter().filter(|s| !s.label.is_empty()).count();
        let (top, panel) = root.split_vertically(PLOT_SIZE.1 - legend_height(labelled));
        let mut chart = axes(&top, title, xr, yr, x_label, y_label)?;
        for (k, s) in series.iter().enumerate() {
            let color = colour(k);
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .copied()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .collect();
            let style = if s.bound {
                color.stroke_width(1)
            } else {
                color.stroke_width(2)
            };
            chart
                .draw_series(LineSeries::new(pts.clone(), style))
                .map_err(|e| e.to_string())?;
            if !s.bound {
                draw_markers(&mut chart, k, &pts)?;
            }
        }
        let entries: Vec<Entry> = series
            .iter()
            .enumerate()
            .filter(|(_, s)| !s.label.is_empty())
            .map(|(k, s)| Entry {
                label: s.label.clone(),
                k,
                kind: if s.bound {
                    EntryKind::Thin
                } else {
                    EntryKind::Marked
                },
            })
            .collect();
        draw_legend(&panel, &entries)
    })
}

/// One box-plot series: its label and (x, [min, q1, median, q3, max]) per box.
pub type BoxSeries = (String, Vec<(f64, [f64; 5])>);

/// Box plots at x positions: (x, [min, q1, median, q3, max]) per series, drawn as whiskers
/// and boxes; `lines` (e.g. the CRLB) are overlaid.
pub fn box_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    boxes: &[BoxSeries],
    lines: &[Series],
) -> Result<(), OutputError> {
    render(path, |root| {
        let xr = range(boxes.iter().flat_map(|b| b.1.iter().map(|p| p.0)));
        let yr = range(
            boxes
                .iter()
                .flat_map(|b| b.1.iter().flat_map(|p| p.1))
                .chain(lines.iter().flat_map(|l| l.points.iter().map(|p| p.1))),
        );
        let entries_n = boxes.len() + lines.len();
        let (top, panel) = root.split_vertically(PLOT_SIZE.1 - legend_height(entries_n));
        let mut chart = axes(&top, title, xr, yr, x_label, y_label)?;
        let n = boxes.len().max(1) as f64;
        let dx = (xr.1 - xr.0) / 60.0;
        let e = |e: plotters::drawing::DrawingAreaErrorKind<_>| e.to_string();
        for (k, (_, pts)) in boxes.iter().enumerate() {
            let color = colour(k);
            let shift = (k as f64 - (n - 1.0) / 2.0) * dx * 1.2;
            for &(x, q) in pts.iter().filter(|(_, q)| q.iter().all(|v| v.is_finite())) {
                let x = x + shift;
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x - dx / 2.0, q[1]), (x + dx / 2.0, q[3])],
                        color.mix(0.5).filled(),
                    )))
                    .map_err(e)?;
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(x, q[0]), (x, q[4])],
                        color.stroke_width(1),
                    )))
                    .map_err(e)?;
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(x - dx / 2.0, q[2]), (x + dx / 2.0, q[2])],
                        BLACK.stroke_width(2),
                    )))
                    .map_err(e)?;
            }
        }
        for (k, s) in lines.iter().enumerate() {
            let color = colour(boxes.len() + k);
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().copied().filter(|p| p.1.is_finite()),
                    color.stroke_width(2),
                ))
                .map_err(e)?;
        }
        let entries: Vec<Entry> = boxes
            .iter()
            .enumerate()
            .map(|(k, (label, _))| Entry {
                label: label.clone(),
                k,
                kind: EntryKind::Filled,
            })
            .chain(lines.iter().enumerate().map(|(k, s)| Entry {
                label: s.label.clone(),
                k: boxes.len() + k,
                kind: EntryKind::Thin,
            }))
            .collect();
        draw_legend(&panel, &entries)
    })
}

/// Width of an image plot's colour bar panel, pixels.
const COLOUR_BAR_W: u32 = 110;

/// The colour of the false-colour maps at `t` in [0, 1] (clamped): blue to red.
fn map_colour(t: f64) -> RGBAColor {
    HSLColor(0.66 * (1.0 - t.clamp(0.0, 1.0)), 0.9, 0.5).to_rgba()
}

/// A vertical colour bar from `lo` (bottom) to `hi` (top) with its values and unit.
fn colour_bar(panel: &Area, lo: f64, hi: f64, unit: &str) -> Result<(), String> {
    let e = |e: plotters::drawing::DrawingAreaErrorKind<_>| e.to_string();
    let (top, bottom) = (70, PLOT_SIZE.1 as i32 - 70);
    let steps = 200;
    for s in 0..steps {
        let y0 = bottom - (bottom - top) * (s + 1) / steps;
        let y1 = bottom - (bottom - top) * s / steps;
        let t = (s as f64 + 0.5) / steps as f64;
        panel
            .draw(&Rectangle::new(
                [(10, y0), (30, y1)],
                map_colour(t).filled(),
            ))
            .map_err(e)?;
    }
    let font = ("sans-serif", 13).into_font();
    for (v, y) in [
        (hi, top),
        (0.5 * (lo + hi), (top + bottom) / 2),
        (lo, bottom),
    ] {
        panel
            .draw(&Text::new(tick(&v), (36, y - 7), font.clone()))
            .map_err(e)?;
    }
    panel
        .draw(&Text::new(unit.to_string(), (10, top - 30), font))
        .map_err(e)
}

/// A false-colour image of `values` (row-major `width` x `height`), NaN drawn grey, with a
/// title and a colour bar of the value range (1st to 99th percentile) in `unit`.
pub fn image_plot(
    path: &Path,
    title: &str,
    unit: &str,
    width: usize,
    height: usize,
    values: &[f64],
) -> Result<(), OutputError> {
    render(path, |root| {
        // Colours span the 1st to 99th percentile, so a few outliers do not wash out the map.
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        let at = |p: f64| {
            v.get(((v.len().max(1) - 1) as f64 * p) as usize)
                .copied()
                .unwrap_or(f64::NAN)
        };
        let (lo, hi) = range([at(0.01), at(0.99)].into_iter());
        let caption = format!("{title} (grey = invalid)");
        let (map, bar) = root.split_horizontally(PLOT_SIZE.0 - COLOUR_BAR_W);
        colour_bar(&bar, lo, hi, unit)?;
        let mut chart = ChartBuilder::on(&map)
            .caption(caption, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..width as f64, height as f64..0.0)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("column (pixel)")
            .y_desc("row (pixel)")
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| e.to_string())?;
        let cells = (0..height)
            .flat_map(|r| (0..width).map(move |c| (r, c)))
            .map(|(r, c)| {
                let v = values[r * width + c];
                let color = if v.is_finite() {
                    map_colour((v - lo) / (hi - lo))
                } else {
                    RGBColor(160, 160, 160).to_rgba()
                };
                Rectangle::new(
                    [(c as f64, r as f64), (c as f64 + 1.0, r as f64 + 1.0)],
                    color.filled(),
                )
            });
        chart.draw_series(cells).map_err(|e| e.to_string())?;
        Ok(())
    })
}

/// Quartiles [min, q1, median, q3, max] of finite values (NaN if none).
pub fn quartiles(values: &[f64]) -> [f64; 5] {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return [f64::NAN; 5];
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| {
        let pos = p * (v.len() - 1) as f64;
        let (i, f) = (pos.floor() as usize, pos.fract());
        v[i] + f * (v[(i + 1).min(v.len() - 1)] - v[i])
    };
    [v[0], q(0.25), q(0.5), q(0.75), v[v.len() - 1]]
}

#[cfg(test)]
mod tests;
