//! Delay sweeps scripted in TOML (`config/sweeps/*.toml`): named sweeps with a scheme
//! (uniform, random, sparse-ruler, explicit), a count, a window, frames per delay, the
//! exposure and how often to repeat; or `scheme = "target"` with `target_mm`, `quantile`
//! (max | p99 | median), `confidence` (with max: the share of frames whose worst pixel
//! meets the target, 0.9), `range_m` and the planner's limits (`max_delays` 16,
//! `max_frames_per_delay` 100, `min_spacing_ns` 0.2) and `replan_above` (1.25: plan again
//! when three frames in a row achieve worse than the target times this; 0 never) and
//! `keep_share` (0.95: the share of the planned pixels the distant-hypothesis test should
//! keep), whose
//! delays and frames per delay are planned when it starts (`super::target`). Any sweep may
//! be `rolling = true`: a depth frame after every raw frame (`crate::acquisition::Rolling`).
//! Every sweep is validated against the delayer's range
//! and 10 ps grid before anything moves; an error names the file, the line, the key and
//! what is allowed.
//!
//! ```toml
//! [[sweep]]
//! name = "lifimax-16"
//! scheme = "uniform"      # uniform | random | sparse-ruler | explicit
//! count = 16
//! start_ns = 17.5
//! width_ns = 9.0
//! frames_per_delay = 1
//! exposure_us = 5000
//! repeat = 0              # 0: until stopped
//! ```

use crate::depth::delay_set::{delay_set, DelaySetError, Scheme};
use crate::depth::planner::lobes::DEFAULT_KEEP_SHARE;
use crate::depth::planner::{Quantile, DEFAULT_CONFIDENCE};
use crate::device::delay::DelayPs;
pub use budget::Budget;
use pptof_base::toml_lines::locate;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// How the delays of a sweep are placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SchemeName {
    Uniform,
    Random,
    SparseRuler,
    Explicit,
    /// Delays and frames per delay planned for a precision when the sweep starts.
    Target,
}

/// One `[[sweep]]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepConfig {
    pub name: String,
    pub scheme: SchemeName,
    pub count: Option<usize>,
    pub start_ns: Option<f64>,
    pub width_ns: Option<f64>,
    /// Explicit delays, ns (scheme = "explicit" only).
    pub delays_ns: Option<Vec<f64>>,
    /// Seed of a random set (scheme = "random" only).
    pub seed: Option<u64>,
    #[serde(default = "one")]
    pub frames_per_delay: usize,
    /// Exposure, µs (5000 unless given; a target sweep without it plans its exposure).
    pub exposure_us: Option<u32>,
    /// Times to run the sweep; 0 runs it until stopped.
    #[serde(default)]
    pub repeat: u32,
    /// scheme = "target": the precision, mm of |z error|.
    pub target_mm: Option<f64>,
    /// scheme = "target": which statistic of the |z error| (max | p99 | median).
    pub quantile: Option<String>,
    /// scheme = "target", quantile = "max": the share of frames whose worst pixel meets
    /// the target (0.9).
    pub confidence: Option<f64>,
    /// scheme = "target": the z-depth range of interest, m.
    pub range_m: Option<[f64; 2]>,
    /// scheme = "target": the planner's limits.
    pub max_delays: Option<usize>,
    pub max_frames_per_delay: Option<usize>,
    pub min_spacing_ns: Option<f64>,
    /// scheme = "target": re-plan when three frames in a row achieve worse than the
    /// target times this (0: never).
    pub replan_above: Option<f64>,
    /// scheme = "target": the share of the planned pixels the distant-hypothesis test
    /// should keep (0.95).
    pub keep_share: Option<f64>,
    /// Cycle the delays one raw frame each and publish a depth frame after every raw
    /// frame from each delay's last `frames_per_delay` frames (`crate::acquisition::Rolling`).
    #[serde(default)]
    pub rolling: bool,
}

fn one() -> usize {
    1
}
/// A sweep's exposure unless it gives one, µs.
pub const DEFAULT_EXPOSURE_US: u32 = 5000;

/// A file of sweeps.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    sweep: Vec<SweepConfig>,
}

/// A validated sweep, ready to run.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    pub name: String,
    /// On the delayer's grid, within its range, distinct.
    pub delays: Vec<DelayPs>,
    pub frames_per_delay: usize,
    pub exposure_us: u32,
    pub repeat: u32,
    /// scheme = "target": what to plan for; `delays` is empty until it is planned.
    pub target: Option<Target>,
    /// A rolling sweep: a depth frame after every raw frame, from each delay's last
    /// `frames_per_delay` frames; `repeat` counts those depth frames.
    pub rolling: bool,
}

/// The precision a `scheme = "target"` sweep asks for, and the planner's limits.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    pub target_m: f64,
    pub quantile: Quantile,
    /// z-depth range of interest, m.
    pub range_m: (f64, f64),
    pub max_delays: usize,
    pub max_frames_per_delay: usize,
    pub min_spacing_ps: u32,
    /// Re-plan when three frames in a row achieve worse than `target_m` times this, from
    /// what they measured (0: never).
    pub replan_above: f64,
    /// The share of the planned pixels the stage's distant-hypothesis test should keep
    /// (`crate::depth::planner::lobes`).
    pub keep_share: f64,
    /// The exposure the file fixed, µs; `None`: the plan chooses it (within the camera's
    /// exposures, frame period and saturation; `crate::depth::planner::exposure`), and
    /// `set_exposure` does not override it.
    pub exposure_us: Option<u32>,
}

/// The fewest delays a sweep may keep after narrowing to the depth range of interest
/// (three unknowns a, b, tau and one more).
pub const MIN_DELAYS: usize = crate::depth::planner::MIN_DELAYS;

impl Sweep {
    /// Its delays inside the window of interest (s), all of them without one.
    pub fn delays_of_interest(&self, window_s: Option<(f64, f64)>) -> Vec<DelayPs> {
        match window_s {
            None => self.delays.clone(),
            Some((lo, hi)) => self
                .delays
                .iter()
                .copied()
                .filter(|d| (lo..=hi).contains(&d.seconds()))
                .collect(),
        }
    }

    /// Whether the window of interest leaves it enough delays to estimate depth, and if
    /// not why, in words.
    pub fn check_window(&self, window_s: Option<(f64, f64)>) -> Result<(), String> {
        if self.target.is_some() && self.delays.is_empty() {
            // Planned when it starts, inside the window.
            return Ok(());
        }
        let kept = self.delays_of_interest(window_s).len();
        if kept >= MIN_DELAYS {
            return Ok(());
        }
        let (lo, hi) = window_s.unwrap_or_default();
        Err(format!(
            "sweep `{}`: the depth range of interest ([depth] range_m) sees only delays in \
             {:.2}-{:.2} ns, which keeps {kept} of its {} delays; allowed: at least {MIN_DELAYS} \
             there (widen range_m, or give the sweep delays in that window)",
            self.name,
            lo * 1e9,
            hi * 1e9,
            self.delays.len()
        ))
    }
}

/// Why a sweep file was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SweepError {
    #[error("cannot read sweeps {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    TooLarge { path: PathBuf, message: String },
    #[error("{path}:{line}: sweep `{sweep}`: `{key}`: {allowed}")]
    Invalid {
        path: PathBuf,
        line: usize,
        sweep: String,
        key: String,
        allowed: String,
    },
}

impl SweepError {
    pub fn kind(&self) -> &'static str {
        match self {
            SweepError::Io { .. } => "io",
            SweepError::Parse { .. } => "parse",
            SweepError::TooLarge { .. } => "too_large",
            SweepError::Invalid { .. } => "invalid",
        }
    }
}

/// Read and validate a sweeps file against a delayer of range `max_ps` and the memory
/// `budget`: the one check of a sweeps file, at start, on SIGHUP and for `load_sweep` (a
/// sweep's delays against the depth range of interest are checked when it starts).
pub fn load_within(path: &Path, max_ps: u32, budget: &Budget) -> Result<Vec<Sweep>, SweepError> {
    let text = std::fs::read_to_string(path).map_err(|source| SweepError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_within(&text, path, max_ps, budget)
}

/// [`load_within`] of a sweeps file's text; `path` names it in errors.
pub fn parse_within(
    text: &str,
    path: &Path,
    max_ps: u32,
    budget: &Budget,
) -> Result<Vec<Sweep>, SweepError> {
    let sweeps = parse(text, path, max_ps)?;
    if let Some(message) = sweeps.iter().find_map(|s| budget.check(s).err()) {
        return Err(SweepError::TooLarge {
            path: path.to_owned(),
            message,
        });
    }
    Ok(sweeps)
}

/// Read and validate a sweeps file against a delayer of range `max_ps`.
pub fn load(path: &Path, max_ps: u32) -> Result<Vec<Sweep>, SweepError> {
    let text = std::fs::read_to_string(path).map_err(|source| SweepError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse(&text, path, max_ps)
}

/// Longest sweep name, characters: names go into every status reply, log line and frame
/// header, so they stay short (a client once loaded names of 400 kB).
pub const MAX_NAME: usize = 64;

/// A sweep's name as an error shows it: control characters escaped, cut to 64 characters,
/// so a hostile name can neither forge a log line nor flood a reply.
fn shown_name(name: &str) -> String {
    let mut shown: String = name
        .chars()
        .take(MAX_NAME)
        .collect::<String>()
        .escape_debug()
        .to_string();
    if name.chars().count() > MAX_NAME {
        shown.push_str("...");
    }
    shown
}

/// The target of a `scheme = "target"` sweep, each key checked.
fn target(s: &SweepConfig, bad: &dyn Fn(&str, String) -> SweepError) -> Result<Target, SweepError> {
    let target_mm = s.target_mm.ok_or_else(|| {
        bad(
            "target_mm",
            "required with scheme = \"target\": the precision, mm".into(),
        )
    })?;
    if !(target_mm.is_finite() && target_mm > 0.0 && target_mm <= 10_000.0) {
        return Err(bad(
            "target_mm",
            format!("{target_mm}; allowed: above 0, at most 10000 mm"),
        ));
    }
    let quantile = match s.quantile.as_deref().unwrap_or("max") {
        "max" => Quantile::Max {
            confidence: s.confidence.unwrap_or(DEFAULT_CONFIDENCE),
        },
        "p99" => Quantile::P99,
        "median" => Quantile::Median,
        q => return Err(bad("quantile", format!("{q:?}; allowed: max, p99, median"))),
    };
    match (quantile.confidence(), s.confidence) {
        (Some(c), _) if !Quantile::valid_confidence(c) => {
            return Err(bad(
                "confidence",
                format!("{c}; allowed: a share of frames above 0 and below 1, e.g. 0.9"),
            ))
        }
        (None, Some(_)) => {
            return Err(bad(
                "confidence",
                "allowed only with quantile = \"max\": p99 and median are statistics of each frame"
                    .into(),
            ))
        }
        _ => {}
    }
    let [near, far] = s.range_m.ok_or_else(|| {
        bad(
            "range_m",
            "required with scheme = \"target\": [near, far], the z-depth range in m".into(),
        )
    })?;
    if !(near.is_finite() && far.is_finite() && 0.0 < near && near < far && far <= 100.0) {
        return Err(bad(
            "range_m",
            format!("[{near}, {far}]; allowed: 0 < near < far <= 100 m"),
        ));
    }
    let max_delays = s.max_delays.unwrap_or(16);
    if !(4..=256).contains(&max_delays) {
        return Err(bad(
            "max_delays",
            format!("{max_delays}; allowed: 4 to 256"),
        ));
    }
    let max_frames_per_delay = s.max_frames_per_delay.unwrap_or(100);
    if !(1..=1000).contains(&max_frames_per_delay) {
        return Err(bad(
            "max_frames_per_delay",
            format!("{max_frames_per_delay}; allowed: 1 to 1000"),
        ));
    }
    let spacing = s.min_spacing_ns.unwrap_or(0.2);
    if !(spacing.is_finite() && (0.0..=50.0).contains(&spacing)) {
        return Err(bad(
            "min_spacing_ns",
            format!("{spacing}; allowed: 0 to 50 ns"),
        ));
    }
    let replan_above = s.replan_above.unwrap_or(1.25);
    if !(replan_above == 0.0 || (1.0..=100.0).contains(&replan_above)) {
        return Err(bad(
            "replan_above",
            format!("{replan_above}; allowed: 0 (never) or 1 to 100"),
        ));
    }
    let keep_share = s.keep_share.unwrap_or(DEFAULT_KEEP_SHARE);
    if !(keep_share > 0.0 && keep_share < 1.0) {
        return Err(bad(
            "keep_share",
            format!("{keep_share}; allowed: a share of pixels above 0 and below 1, e.g. 0.95"),
        ));
    }
    Ok(Target {
        replan_above,
        keep_share,
        exposure_us: s.exposure_us,
        target_m: target_mm * 1e-3,
        quantile,
        range_m: (near, far),
        max_delays,
        max_frames_per_delay,
        min_spacing_ps: (spacing * 1e3).round() as u32,
    })
}

/// Parse and validate sweeps text; `path` names it in errors.
///
/// Length: one flat list of checks, one per key of a sweep, in the order the docs list
/// them.
pub fn parse(text: &str, path: &Path, max_ps: u32) -> Result<Vec<Sweep>, SweepError> {
    let file: SweepFile = toml::from_str(text).map_err(|e| {
        let mut message = e.to_string().trim_end().replace("TOML parse error at ", "");
        // `[sweep.NAME]` makes `sweep` a table, where the file holds an array of them.
        if message.contains("invalid type: map, expected a sequence") {
            message.push_str(
                "\nallowed: each sweep as a [[sweep]] table (two brackets: one of an array \
                 of tables) with its name inside, `name = \"...\"`, not [sweep.NAME]",
            );
        }
        SweepError::Parse {
            path: path.to_owned(),
            message,
        }
    })?;
    let mut out: Vec<Sweep> = Vec::new();
    for (i, s) in file.sweep.iter().enumerate() {
        let bad = |key: &str, allowed: String| SweepError::Invalid {
            path: path.to_owned(),
            line: locate(text, "sweep", i, key),
            sweep: shown_name(&s.name),
            key: key.to_string(),
            allowed,
        };
        if s.name.trim().is_empty()
            || s.name.chars().count() > MAX_NAME
            || s.name.chars().any(char::is_control)
            || out.iter().any(|o| o.name == s.name)
        {
            return Err(bad(
                "name",
                format!("a non-empty name of at most {MAX_NAME} characters, none a control character, unique in the file"),
            ));
        }
        let only = |key: &str, present: bool, scheme: &str| -> Result<(), SweepError> {
            if present {
                Err(bad(key, format!("allowed only with scheme = \"{scheme}\"")))
            } else {
                Ok(())
            }
        };
        if s.scheme != SchemeName::Explicit {
            only("delays_ns", s.delays_ns.is_some(), "explicit")?;
        }
        if s.scheme != SchemeName::Random {
            only("seed", s.seed.is_some(), "random")?;
        }
        if s.scheme != SchemeName::Target {
            for (k, present) in [
                ("target_mm", s.target_mm.is_some()),
                ("quantile", s.quantile.is_some()),
                ("confidence", s.confidence.is_some()),
                ("range_m", s.range_m.is_some()),
                ("max_delays", s.max_delays.is_some()),
                ("max_frames_per_delay", s.max_frames_per_delay.is_some()),
                ("min_spacing_ns", s.min_spacing_ns.is_some()),
                ("replan_above", s.replan_above.is_some()),
                ("keep_share", s.keep_share.is_some()),
            ] {
                only(k, present, "target")?;
            }
        }
        let exposure_us = s.exposure_us.unwrap_or(DEFAULT_EXPOSURE_US);
        if !(1..=50_000).contains(&exposure_us) {
            return Err(bad(
                "exposure_us",
                format!("{exposure_us}; allowed: 1 to 50000 us"),
            ));
        }
        if s.scheme == SchemeName::Target {
            for (k, present) in [
                ("delays_ns", s.delays_ns.is_some()),
                ("count", s.count.is_some()),
                ("start_ns", s.start_ns.is_some()),
                ("width_ns", s.width_ns.is_some()),
            ] {
                if present {
                    return Err(bad(
                        k,
                        "not with scheme = \"target\": the planner chooses the delays".into(),
                    ));
                }
            }
            if s.frames_per_delay != 1 {
                return Err(bad("frames_per_delay", "not with scheme = \"target\": the planner chooses it (max_frames_per_delay bounds it)".into()));
            }
            out.push(Sweep {
                name: s.name.clone(),
                delays: Vec::new(),
                frames_per_delay: 0,
                exposure_us,
                repeat: s.repeat,
                target: Some(target(s, &bad)?),
                rolling: s.rolling,
            });
            continue;
        }
        let max_ns = max_ps as f64 / 1000.0;
        let scheme = match s.scheme {
            SchemeName::Uniform => Scheme::Uniform,
            SchemeName::Random => Scheme::Random {
                seed: s.seed.unwrap_or(1),
            },
            SchemeName::SparseRuler => Scheme::SparseRuler,
            SchemeName::Target => unreachable!("a target sweep was taken above"),
            SchemeName::Explicit => {
                let d = s.delays_ns.as_ref().ok_or_else(|| {
                    bad("delays_ns", "required with scheme = \"explicit\"".into())
                })?;
                for (k, key) in [
                    ("count", s.count.is_some()),
                    ("start_ns", s.start_ns.is_some()),
                    ("width_ns", s.width_ns.is_some()),
                ] {
                    only(k, key, "uniform, random or sparse-ruler")?;
                }
                Scheme::Explicit(d.iter().map(|ns| ns * 1e-9).collect())
            }
        };
        let (m, start, width) = if s.scheme == SchemeName::Explicit {
            (0, 0.0, 0.0)
        } else {
            let m = s
                .count
                .ok_or_else(|| bad("count", "required: the number of delays, 2 to 1000".into()))?;
            if !(2..=1000).contains(&m) {
                return Err(bad("count", format!("{m}; allowed: 2 to 1000")));
            }
            let start = s.start_ns.unwrap_or(0.0);
            let width = s.width_ns.ok_or_else(|| {
                bad(
                    "width_ns",
                    format!(
                        "required: the window's width, ns, with start_ns + width_ns <= {max_ns}"
                    ),
                )
            })?;
            if !(start.is_finite() && start >= 0.0) {
                return Err(bad(
                    "start_ns",
                    format!("{start}; allowed: 0 to {max_ns} ns"),
                ));
            }
            if !(width.is_finite() && width > 0.0 && start + width <= max_ns + 1e-9) {
                return Err(bad("width_ns", format!("{width}; allowed: (0, {}] ns so the window ends within the delayer's {max_ns} ns", max_ns - start)));
            }
            (m, start * 1e-9, width * 1e-9)
        };
        let delays = delay_set(&scheme, m, start, width, max_ps as f64 * 1e-12).map_err(|e| match e {
            DelaySetError::Collision(a, _) => bad(
                if s.scheme == SchemeName::Explicit { "delays_ns" } else { "count" },
                format!("delays collide at {a} on the 10 ps grid; use fewer delays or a wider window"),
            ),
            DelaySetError::Window { start, .. } => bad("delays_ns", format!("{} ns is beyond the delayer's {max_ns} ns", start * 1e9)),
            other => bad("delays_ns", other.to_string()),
        })?;
        if s.frames_per_delay == 0 || s.frames_per_delay > 1000 {
            return Err(bad(
                "frames_per_delay",
                format!("{}; allowed: 1 to 1000", s.frames_per_delay),
            ));
        }
        out.push(Sweep {
            name: s.name.clone(),
            delays,
            frames_per_delay: s.frames_per_delay,
            exposure_us,
            repeat: s.repeat,
            target: None,
            rolling: s.rolling,
        });
    }
    if out.is_empty() {
        return Err(SweepError::Parse {
            path: path.to_owned(),
            message: "no [[sweep]] in the file".into(),
        });
    }
    Ok(out)
}

mod budget;
#[cfg(test)]
mod tests;
