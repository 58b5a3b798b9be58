//! Delay sweeps scripted in TOML (`config/sweeps/*.toml`): named sweeps with a scheme
//! (uniform, random, sparse-ruler, explicit), a count, a window, frames per delay, the
//! exposure and how often to repeat. Every sweep is validated against the delayer's range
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
use crate::device::delay::DelayPs;
use hw_sim::scene::locate;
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
    #[serde(default = "default_exposure")]
    pub exposure_us: u32,
    /// Times to run the sweep; 0 runs it until stopped.
    #[serde(default)]
    pub repeat: u32,
}

fn one() -> usize {
    1
}
fn default_exposure() -> u32 {
    5000
}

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
        let kept = self.delays_of_interest(window_s).len();
        if kept >= MIN_DELAYS {
            return Ok(());
        }
        let (lo, hi) = window_s.unwrap_or_default();
        Err(format!(
            "sweep `{}`: the depth range of interest ([depth] range_m) sees only delays in              {:.2}-{:.2} ns, which keeps {kept} of its {} delays; allowed: at least {MIN_DELAYS}              there (widen range_m, or give the sweep delays in that window)",
            self.name,
            lo * 1e9,
            hi * 1e9,
            self.delays.len()
        ))
    }
}

/// The memory a sweep may take, as `[daemon] memory_budget_mb` bounds it: every sweep's raw
/// A - B and A + B (two f32 per pixel and delay) in each of the places a sweep can wait at
/// once (the acquisition filling one, the depth stage's queue, each worker's).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Budget {
    /// Pixels per frame.
    pub pixels: usize,
    /// Raw sweeps that can be held at once.
    pub in_flight: usize,
    /// The budget, bytes.
    pub bytes: u64,
}

impl Budget {
    /// Bytes of raw sweeps in flight for a sweep of `delays` delays.
    pub fn sweep_bytes(&self, delays: usize) -> u64 {
        delays as u64 * self.pixels as u64 * 8 * self.in_flight as u64
    }

    /// Whether `s` fits, and if not its size against the budget in words.
    pub fn check(&self, s: &Sweep) -> Result<(), String> {
        let need = self.sweep_bytes(s.delays.len());
        if need <= self.bytes {
            return Ok(());
        }
        Err(format!(
            "sweep `{}`: {} delays x {} pixels x 8 bytes x {} sweeps in flight = {} MB; allowed: \
             at most [daemon] memory_budget_mb = {} MB (at most {} delays here)",
            s.name,
            s.delays.len(),
            self.pixels,
            self.in_flight,
            need.div_ceil(1 << 20),
            self.bytes >> 20,
            self.bytes / (self.pixels as u64 * 8 * self.in_flight as u64).max(1)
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
            SweepError::Invalid { .. } => "invalid",
        }
    }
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

/// Parse and validate sweeps text; `path` names it in errors.
pub fn parse(text: &str, path: &Path, max_ps: u32) -> Result<Vec<Sweep>, SweepError> {
    let file: SweepFile = toml::from_str(text).map_err(|e| SweepError::Parse {
        path: path.to_owned(),
        message: e.to_string().trim_end().replace("TOML parse error at ", ""),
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
        let max_ns = max_ps as f64 / 1000.0;
        let scheme = match s.scheme {
            SchemeName::Uniform => Scheme::Uniform,
            SchemeName::Random => Scheme::Random {
                seed: s.seed.unwrap_or(1),
            },
            SchemeName::SparseRuler => Scheme::SparseRuler,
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
        if !(1..=50_000).contains(&s.exposure_us) {
            return Err(bad(
                "exposure_us",
                format!("{}; allowed: 1 to 50000 us", s.exposure_us),
            ));
        }
        out.push(Sweep {
            name: s.name.clone(),
            delays,
            frames_per_delay: s.frames_per_delay,
            exposure_us: s.exposure_us,
            repeat: s.repeat,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_budget_refuses_a_sweep_that_cannot_fit_and_says_its_size() {
        let b = Budget {
            pixels: 640 * 240,
            in_flight: 4,
            bytes: 1024 << 20,
        };
        let sweep = |n: usize| Sweep {
            name: format!("n{n}"),
            delays: (0..n as u32).map(|i| DelayPs(i * 10)).collect(),
            frames_per_delay: 1,
            exposure_us: 5000,
            repeat: 0,
        };
        // The calibration sweep (201 delays) fits the default 1 GB at 640 x 240.
        assert!(b.check(&sweep(201)).is_ok());
        let e = b.check(&sweep(5001)).unwrap_err();
        assert!(e.starts_with("sweep `n5001`: 5001 delays x 153600 pixels x 8 bytes x 4 sweeps in flight = 23443 MB"), "{e}");
        assert!(e.contains("at most 218 delays here"), "{e}");
        assert!(b.check(&sweep(218)).is_ok() && b.check(&sweep(219)).is_err());
    }
    use crate::device::delay::DEFAULT_MAX_PS;

    const FILE: &str = r#"
[[sweep]]
name = "paper-m4"
scheme = "uniform"
count = 4
width_ns = 37.5

[[sweep]]
name = "ruler"
scheme = "sparse-ruler"
count = 8
start_ns = 1.0
width_ns = 23.0
frames_per_delay = 4

[[sweep]]
name = "by-hand"
scheme = "explicit"
delays_ns = [0.0, 10.0, 12.34]
repeat = 3
"#;

    #[test]
    fn sweeps_parse_and_map_onto_the_grid() {
        let s = parse(FILE, Path::new("s.toml"), DEFAULT_MAX_PS).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(
            s[0].delays,
            vec![
                DelayPs(0),
                DelayPs(12_500),
                DelayPs(25_000),
                DelayPs(37_500)
            ]
        );
        // Marks {0, 1, 2, 11, 15, 18, 21, 23} over 23 ns from 1 ns.
        assert_eq!(
            s[1].delays.iter().map(|d| d.0).collect::<Vec<_>>(),
            vec![1000, 2000, 3000, 12000, 16000, 19000, 22000, 24000]
        );
        assert_eq!((s[1].frames_per_delay, s[1].exposure_us), (4, 5000));
        assert_eq!((s[2].delays[2], s[2].repeat), (DelayPs(12_340), 3));
    }

    #[test]
    fn bad_sweeps_name_file_line_key_and_range() {
        let e = parse(
            &FILE.replace("width_ns = 37.5", "width_ns = 60"),
            Path::new("s.toml"),
            DEFAULT_MAX_PS,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("s.toml:6: sweep `paper-m4`: `width_ns`: 60; allowed: (0, 50] ns"),
            "{e}"
        );
        let e = parse(
            &FILE.replace("[0.0, 10.0, 12.34]", "[0.0, 10.0, 70]"),
            Path::new("s.toml"),
            DEFAULT_MAX_PS,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("s.toml:19") && e.contains("70 ns is beyond the delayer's 50 ns"),
            "{e}"
        );
        let e = parse(
            &FILE.replace("count = 8", "count = 8\nseed = 3"),
            Path::new("s.toml"),
            DEFAULT_MAX_PS,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("`seed`: allowed only with scheme = \"random\""),
            "{e}"
        );
        let e = parse(
            &FILE.replace("count = 4", "count = 4000"),
            Path::new("s.toml"),
            DEFAULT_MAX_PS,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`count`: 4000; allowed: 2 to 1000"), "{e}");
        let e = parse(
            &FILE.replace("width_ns = 37.5", "width_ns = 0.02"),
            Path::new("s.toml"),
            DEFAULT_MAX_PS,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("collide"), "{e}");
        let e = parse(
            &FILE.replace("scheme = \"uniform\"", "scheme = \"chirp\""),
            Path::new("s.toml"),
            DEFAULT_MAX_PS,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("line 4") && e.contains("uniform") && e.contains("sparse-ruler"),
            "{e}"
        );
        let e = parse(
            &FILE.replace("name = \"ruler\"", "name = \"paper-m4\""),
            Path::new("s.toml"),
            DEFAULT_MAX_PS,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("unique"), "{e}");
        // Names too long or with control characters, shown escaped and cut.
        for name in ["x".repeat(400_000), "a\nINFO forged".to_string()] {
            let e = parse(
                &FILE.replace("name = \"ruler\"", &format!("name = {name:?}")),
                Path::new("s.toml"),
                DEFAULT_MAX_PS,
            )
            .unwrap_err()
            .to_string();
            assert!(e.contains("at most 64 characters"), "{e}");
            assert!(!e.contains('\n') && e.len() < 400, "{e}");
        }
        // A delayer with a shorter range refuses what a 50 ns one takes.
        let e = parse(FILE, Path::new("s.toml"), 30_000)
            .unwrap_err()
            .to_string();
        assert!(e.contains("paper-m4") && e.contains("30 ns"), "{e}");
    }

    #[test]
    fn the_shipped_sweeps_are_valid() {
        for entry in
            std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sweeps")).unwrap()
        {
            let p = entry.unwrap().path();
            let s = load(&p, DEFAULT_MAX_PS).unwrap();
            assert!(!s.is_empty(), "{}", p.display());
        }
    }
}
