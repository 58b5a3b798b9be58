//! What every study writes: CSV tables, PNG plots (800 x 600, labelled axes with units and a
//! legend) and a short summary.md.

mod drawn;
mod legend;
mod map;

use drawn::note;
pub use drawn::{drawn_under, Drawn};
use legend::{draw_legend, legend_height, Entry, EntryKind};
pub use map::image_plot;
#[cfg(test)]
use map::COLOUR_BAR_W;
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

/// Format a number for a CSV cell (NaN stays "NaN", infinities are "inf" and "-inf").
pub fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.6e}")
    } else if v.is_nan() {
        "NaN".into()
    } else if v > 0.0 {
        "inf".into()
    } else {
        "-inf".into()
    }
}

/// A summary's comparison with the paper: one row per quantity, with the paper's value,
/// ours in the paper's setting (on-grid truth), ours in the realistic one, and the verdict.
pub fn paper_table(rows: &[[String; 5]]) -> String {
    let mut t = String::from(
        "| quantity | paper | ours, paper's setting | ours, realistic | verdict |\n|---|---|---|---|---|\n",
    );
    for r in rows {
        t.push_str(&format!("| {} |\n", r.join(" | ")));
    }
    t
}

/// How a plot's y axis maps its values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    Linear,
    /// Decades: values are drawn at log10(v) and labelled with v; values <= 0 (an exact
    /// zero error, say) have no place on it and are not drawn.
    Log10,
}

impl Scale {
    fn to_axis(self, v: f64) -> f64 {
        match self {
            Scale::Linear => v,
            Scale::Log10 if v > 0.0 => v.log10(),
            Scale::Log10 => f64::NAN,
        }
    }
}

/// The colour of series `k`, as stored in the PNG.
fn rgb(k: usize) -> [u8; 3] {
    let c = colour(k);
    [c.0, c.1, c.2]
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

/// Series `k`'s markers at `pts`: circles, triangles, squares or crosses, by `k / 10`,
/// `grow` pixels larger than the usual 3 (so that a marker drawn later, smaller, on the
/// same spot leaves a ring of this one showing).
fn draw_markers(chart: &mut Chart, k: usize, pts: &[(f64, f64)], grow: i32) -> Result<(), String> {
    let c = colour(k);
    let e = |e: plotters::drawing::DrawingAreaErrorKind<_>| e.to_string();
    let p = pts.iter().copied();
    let r = 3 + grow;
    match (k / PALETTE.len()) % 4 {
        0 => chart
            .draw_series(p.map(|p| Circle::new(p, r, c.filled())))
            .map(|_| ()),
        1 => chart
            .draw_series(p.map(|p| TriangleMarker::new(p, r + 1, c.filled())))
            .map(|_| ()),
        2 => chart
            .draw_series(
                p.map(|p| EmptyElement::at(p) + Rectangle::new([(-r, -r), (r, r)], c.filled())),
            )
            .map(|_| ()),
        _ => chart
            .draw_series(p.map(|p| Cross::new(p, r + 1, c.stroke_width(2))))
            .map(|_| ()),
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
        return format!("{v:.1e}").replace(".0e", "e");
    }
    if (v - v.round()).abs() < 1e-9 * a.max(1.0) {
        return format!("{}", v.round() as i64);
    }
    let s = format!("{v:.4}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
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
    (x_label, y_label): (&str, &str),
    (x_scale, scale): (Scale, Scale),
) -> Result<Chart<'a, 'b>, String> {
    // A log axis's ticks fall every fifth of a decade or so: two significant digits
    // (1, 1.6, 2.5, 4, 6.3, 10) say where they are.
    let decade = |v: &f64| {
        let x = 10f64.powf(*v);
        let digits = 1 - x.abs().log10().floor() as i32;
        let r = 10f64.powi(digits);
        tick(&((x * r).round() / r))
    };
    let pick = |s: Scale| -> &dyn Fn(&f64) -> String {
        if s == Scale::Log10 {
            &decade
        } else {
            &tick
        }
    };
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
        .x_label_formatter(pick(x_scale))
        .y_label_formatter(pick(scale))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(chart)
}

/// A line plot of `series` with titled, unit-labelled axes (y on `scale`) and a legend
/// under it.
pub fn line_plot(
    path: &Path,
    title: &str,
    labels: (&str, &str),
    series: &[Series],
    scale: Scale,
) -> Result<(), OutputError> {
    line_plot_on(path, title, labels, series, (Scale::Linear, scale))
}

/// [`line_plot`] with the x axis on a scale too (decades on both, for data spanning them).
pub fn line_plot_on(
    path: &Path,
    title: &str,
    (x_label, y_label): (&str, &str),
    series: &[Series],
    (x_scale, scale): (Scale, Scale),
) -> Result<(), OutputError> {
    // Unlabelled series (the eye diagram's traces after the first) have no entry.
    let labelled = series.iter().filter(|s| !s.label.is_empty()).count();
    let data_rows = PLOT_SIZE.1 - legend_height(labelled);
    let on_axes = |s: &Series| -> Vec<(f64, f64)> {
        s.points
            .iter()
            .map(|p| (x_scale.to_axis(p.0), scale.to_axis(p.1)))
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect()
    };
    // A series with nothing to draw (no valid estimate at all, say) is named in the title
    // rather than left to look hidden.
    let empty: Vec<&str> = series
        .iter()
        .filter(|s| !s.label.is_empty() && on_axes(s).is_empty())
        .map(|s| s.label.as_str())
        .collect();
    let title = if empty.is_empty() {
        title.to_string()
    } else {
        format!("{title} (no data: {})", empty.join(", "))
    };
    let title = title.as_str();
    render(path, |root| {
        let xr = range(
            series
                .iter()
                .flat_map(|s| on_axes(s).into_iter().map(|p| p.0)),
        );
        let yr = range(
            series
                .iter()
                .flat_map(|s| on_axes(s).into_iter().map(|p| p.1)),
        );
        let (top, panel) = root.split_vertically(data_rows);
        let mut chart = axes(&top, title, xr, yr, (x_label, y_label), (x_scale, scale))?;
        // Lone points (one per series, as in the runtime plot) are drawn after the lines,
        // so no line covers them, and each a pixel larger than the next, so that points on
        // one spot all show.
        let lone = series.iter().filter(|s| s.points.len() == 1).count();
        let mut lone_seen = 0;
        let (single, lines): (Vec<_>, Vec<_>) = series
            .iter()
            .enumerate()
            .partition(|(_, s)| s.points.len() == 1);
        for (k, s) in lines.into_iter().chain(single) {
            let color = colour(k);
            let pts = on_axes(s);
            let style = if s.bound {
                color.stroke_width(1)
            } else {
                color.stroke_width(2)
            };
            chart
                .draw_series(LineSeries::new(pts.clone(), style))
                .map_err(|e| e.to_string())?;
            if !s.bound {
                let grow = if s.points.len() == 1 {
                    lone.saturating_sub(1 + lone_seen) as i32
                } else {
                    0
                };
                lone_seen += usize::from(s.points.len() == 1);
                draw_markers(&mut chart, k, &pts, grow)?;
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
    })?;
    note(Drawn {
        path: path.to_owned(),
        series: series
            .iter()
            .enumerate()
            .filter(|(_, s)| !on_axes(s).is_empty())
            .map(|(k, s)| (s.label.clone(), rgb(k)))
            .collect(),
        data_rows,
    });
    Ok(())
}

/// One box-plot series: its label and (x, [min, q1, median, q3, max]) per box.
pub type BoxSeries = (String, Vec<(f64, [f64; 5])>);

/// Box plots at x positions: (x, [min, q1, median, q3, max]) per series, drawn as whiskers
/// and boxes; `lines` (e.g. the CRLB) are overlaid; y on `scale` (a box with a value the
/// scale cannot place is not drawn).
pub fn box_plot(
    path: &Path,
    title: &str,
    (x_label, y_label): (&str, &str),
    (boxes, lines): (&[BoxSeries], &[Series]),
    scale: Scale,
) -> Result<(), OutputError> {
    let boxes: Vec<BoxSeries> = boxes
        .iter()
        .map(|(label, pts)| {
            let pts = pts.iter().map(|(x, q)| (*x, q.map(|v| scale.to_axis(v))));
            (label.clone(), pts.collect())
        })
        .collect();
    let lines: Vec<Series> = lines
        .iter()
        .map(|s| Series {
            label: s.label.clone(),
            points: s.points.iter().map(|p| (p.0, scale.to_axis(p.1))).collect(),
            bound: s.bound,
        })
        .collect();
    let entries_n = boxes.len() + lines.len();
    let data_rows = PLOT_SIZE.1 - legend_height(entries_n);
    render(path, |root| {
        let xr = range(boxes.iter().flat_map(|b| b.1.iter().map(|p| p.0)));
        let yr = range(
            boxes
                .iter()
                .flat_map(|b| b.1.iter().flat_map(|p| p.1))
                .chain(lines.iter().flat_map(|l| l.points.iter().map(|p| p.1))),
        );
        let (top, panel) = root.split_vertically(data_rows);
        let mut chart = axes(
            &top,
            title,
            xr,
            yr,
            (x_label, y_label),
            (Scale::Linear, scale),
        )?;
        let n = boxes.len().max(1) as f64;
        let dx = (xr.1 - xr.0) / 60.0;
        let e = |e: plotters::drawing::DrawingAreaErrorKind<_>| e.to_string();
        for (k, (_, pts)) in boxes.iter().enumerate() {
            let color = colour(k);
            let shift = (k as f64 - (n - 1.0) / 2.0) * dx * 1.2;
            // A minimum the scale cannot place (an exact zero on a log axis) leaves the
            // whisker starting at the first quartile; nothing is drawn at a made-up value.
            for &(x, mut q) in pts
                .iter()
                .filter(|(_, q)| q[1..].iter().all(|v| v.is_finite()))
            {
                if !q[0].is_finite() {
                    q[0] = q[1];
                }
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
    })?;
    let labels = boxes
        .iter()
        .map(|b| &b.0)
        .chain(lines.iter().map(|l| &l.label));
    note(Drawn {
        path: path.to_owned(),
        series: labels
            .enumerate()
            .map(|(k, l)| (l.clone(), rgb(k)))
            .collect(),
        data_rows,
    });
    Ok(())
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
