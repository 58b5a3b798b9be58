//! The legend panel under a chart: two columns of entries, each its sample (a marked
//! line, a thin line or a filled box) in the series' colour and its label.

use super::{colour, Area, PALETTE};
use plotters::prelude::*;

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

/// Height of the legend panel under the chart for `n` entries in two columns, pixels.
pub(super) fn legend_height(n: usize) -> u32 {
    if n == 0 {
        0
    } else {
        12 + 18 * n.div_ceil(2) as u32
    }
}

/// An entry of the legend panel: its label, colour, and whether it is a line with markers
/// (series `k`'s marker), a thin line (a bound) or a filled box.
pub(super) struct Entry {
    pub(super) label: String,
    pub(super) k: usize,
    pub(super) kind: EntryKind,
}

#[derive(Clone, Copy, PartialEq)]
pub(super) enum EntryKind {
    Marked,
    Thin,
    Filled,
}

/// The legend in its own panel under the chart, never over the data: two columns of
/// entries, each its sample (line, marker or box) and its label.
pub(super) fn draw_legend(panel: &Area, entries: &[Entry]) -> Result<(), String> {
    let e = |e: plotters::drawing::DrawingAreaErrorKind<_>| e.to_string();
    let (w, _) = panel.dim_in_pixel();
    let col_w = (w as i32 - 40) / 2;
    for (i, entry) in entries.iter().enumerate() {
        let x = 30 + (i % 2) as i32 * col_w;
        let y = 12 + (i / 2) as i32 * 18;
        let c = colour(entry.k);
        match entry.kind {
            EntryKind::Filled => {
                let corners = [(x, y - 5), (x + 22, y + 5)];
                panel
                    .draw(&Rectangle::new(corners, c.mix(0.5).filled()))
                    .map_err(e)?;
                panel
                    .draw(&Rectangle::new(corners, c.stroke_width(1)))
                    .map_err(e)?;
            }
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
