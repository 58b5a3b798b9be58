//! What every study writes: CSV tables, PNG plots (800 x 600, labelled axes with units and a
//! legend) and a short summary.md; and a progress bar on a terminal.

use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Size of every plot, pixels.
pub const PLOT_SIZE: (u32, u32) = (800, 600);

/// The embedded font (DejaVu Sans, assets/DejaVuSans-LICENSE.txt), registered once.
fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let font: &'static [u8] = include_bytes!("../../assets/DejaVuSans.ttf");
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

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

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
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(chart)
}

/// The legend box.
fn legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>) -> Result<(), String> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(|e| e.to_string())
}

/// A line plot of `series` with titled, unit-labelled axes and a legend.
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
        let mut chart = axes(root, title, xr, yr, x_label, y_label)?;
        for (k, s) in series.iter().enumerate() {
            let color = PALETTE[k % PALETTE.len()];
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
                .map_err(|e| e.to_string())?
                .label(s.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
            if !s.bound {
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.filled())))
                    .map_err(|e| e.to_string())?;
            }
        }
        legend(&mut chart)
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
        let mut chart = axes(root, title, xr, yr, x_label, y_label)?;
        let n = boxes.len().max(1) as f64;
        let dx = (xr.1 - xr.0) / 60.0;
        let e = |e: plotters::drawing::DrawingAreaErrorKind<_>| e.to_string();
        for (k, (label, pts)) in boxes.iter().enumerate() {
            let color = PALETTE[k % PALETTE.len()];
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
            chart
                .draw_series(std::iter::empty::<Circle<(f64, f64), u32>>())
                .map_err(e)?
                .label(label.clone())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 14, y + 5)], color.mix(0.5).filled())
                });
        }
        for (k, s) in lines.iter().enumerate() {
            let color = PALETTE[(boxes.len() + k) % PALETTE.len()];
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().copied().filter(|p| p.1.is_finite()),
                    color.stroke_width(2),
                ))
                .map_err(e)?
                .label(s.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
        }
        legend(&mut chart)
    })
}

/// A false-colour image of `values` (row-major `width` x `height`), NaN drawn grey, with a
/// title and the value range in the caption.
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
        let caption = format!("{title} (colours {lo:.4} .. {hi:.4} {unit}; grey = invalid)");
        let mut chart = ChartBuilder::on(root)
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
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| e.to_string())?;
        let cells = (0..height)
            .flat_map(|r| (0..width).map(move |c| (r, c)))
            .map(|(r, c)| {
                let v = values[r * width + c];
                let color = if v.is_finite() {
                    let t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
                    HSLColor(0.66 * (1.0 - t), 0.9, 0.5).to_rgba()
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

/// A progress bar on stderr (indicatif) when it is a terminal, nothing otherwise: the
/// studies and the long offline commands (`simulate`, `record`, `replay`) show one.
pub struct Progress {
    bar: indicatif::ProgressBar,
}

impl Progress {
    /// A bar of `total` steps labelled `label`.
    pub fn new(label: &str, total: usize) -> Progress {
        let bar = indicatif::ProgressBar::with_draw_target(
            Some(total.max(1) as u64),
            indicatif::ProgressDrawTarget::stderr(),
        );
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{prefix} [{bar:30}] {pos}/{len} {elapsed}, eta {eta} {msg}",
            )
            .expect("a valid template")
            .progress_chars("#> "),
        );
        bar.set_prefix(label.to_string());
        Progress { bar }
    }

    /// A counter without a known end (a recording's sweeps).
    pub fn counter(label: &str) -> Progress {
        let bar =
            indicatif::ProgressBar::with_draw_target(None, indicatif::ProgressDrawTarget::stderr());
        bar.set_style(
            indicatif::ProgressStyle::with_template("{prefix} {spinner} {pos} {elapsed} {msg}")
                .expect("a valid template"),
        );
        bar.set_prefix(label.to_string());
        Progress { bar }
    }

    /// One step done.
    pub fn tick(&mut self) {
        self.bar.inc(1);
        if self.bar.length().is_some_and(|n| self.bar.position() >= n) {
            self.bar.finish();
        }
    }

    /// A short note after the count (the current step's name).
    pub fn note(&self, text: String) {
        self.bar.set_message(text);
    }

    /// Whether the bar is drawn (stderr is a terminal): where it is not, commands print
    /// their one line per step as before.
    pub fn drawn(&self) -> bool {
        !self.bar.is_hidden()
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.bar.abandon();
    }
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
