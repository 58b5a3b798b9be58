//! What each plot drew, kept so that a test can check the PNGs the studies wrote: every
//! series' colour must be among the data area's pixels (no series hidden under another or
//! drawn off the axes), and the legend panel must lie below the data area.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// One plot as drawn: its file, the colour of each of its series, and the height of its
/// data area (rows 0 to `data_rows`; the legend panel is below it).
#[derive(Debug, Clone)]
pub struct Drawn {
    pub path: PathBuf,
    /// (label, RGB) per series, in drawing order.
    pub series: Vec<(String, [u8; 3])>,
    pub data_rows: u32,
}

static DRAWN: Mutex<Vec<Drawn>> = Mutex::new(Vec::new());

/// Note a plot that was written.
pub(super) fn note(d: Drawn) {
    DRAWN.lock().unwrap_or_else(|e| e.into_inner()).push(d);
}

/// The plots written under `dir` so far in this process (the latest drawing of each file).
pub fn drawn_under(dir: &Path) -> Vec<Drawn> {
    let all = DRAWN.lock().unwrap_or_else(|e| e.into_inner());
    let mut out: Vec<Drawn> = Vec::new();
    for d in all.iter().filter(|d| d.path.starts_with(dir)) {
        out.retain(|o| o.path != d.path);
        out.push(d.clone());
    }
    out
}
