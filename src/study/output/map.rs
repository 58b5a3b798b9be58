//! False-colour maps (depth, error): the image with pixel axes and a colour bar of its
//! value range.

use super::{range, render, tick, Area, OutputError, PLOT_SIZE};
use plotters::prelude::*;
use std::path::Path;
/// Width of an image plot's colour bar panel, pixels.
pub(super) const COLOUR_BAR_W: u32 = 110;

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
