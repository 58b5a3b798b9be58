//! Scene files: the bench described in TOML (`config/scenes/*.toml`).
//!
//! A scene names the light source, the emitter, the reference photodiode and threshold,
//! the camera and its sensor, the objects in view, optional extra echoes (K > 1, eq. 12),
//! ambient light and the fixed depth offset d_o. Every length is in metres, every time in
//! seconds. Unknown keys are errors; every value is range-checked, and an error names the
//! file, the line, the key and the allowed range. See `docs/scene-format.md`.

use crate::camera::Camera;
use crate::geometry::Vec3;
use crate::primitives::{BoehlerStar, BoxShape, Plane, Primitive};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Why a scene could not be loaded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SceneError {
    #[error("cannot read scene {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}:{line}: `{key}` = {value}: {allowed}")]
    Invalid {
        path: PathBuf,
        line: usize,
        key: String,
        value: String,
        allowed: String,
    },
    #[error(transparent)]
    Capture(#[from] crate::scope_csv::CsvError),
}

impl SceneError {
    /// A short machine-readable kind for callers that act on errors.
    pub fn kind(&self) -> &'static str {
        match self {
            SceneError::Io { .. } => "io",
            SceneError::Parse { .. } => "parse",
            SceneError::Invalid { .. } => "invalid",
            SceneError::Capture(_) => "capture",
        }
    }
}

/// Which light source lights the scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    Openvlc,
    Lifimax,
    Csv,
}

/// `[source]`: the lamp's modulation. Keys that do not apply to `kind` are errors.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceConfig {
    pub kind: SourceKind,
    #[serde(default = "one")]
    pub seed: u64,
    /// Capture file for `kind = "csv"`, relative to the scene file.
    pub path: Option<PathBuf>,
    pub led_tau_s: Option<f64>,
    // OpenVLC
    pub bit_rate_hz: Option<f64>,
    pub samples_per_bit: Option<usize>,
    pub bits: Option<usize>,
    // LiFiMAX
    pub symbol_rate_hz: Option<f64>,
    pub carrier_hz: Option<f64>,
    pub rolloff: Option<f64>,
    pub qam_order: Option<u32>,
    pub samples_per_symbol: Option<usize>,
    pub symbols: Option<usize>,
    pub modulation_index: Option<f64>,
}

/// `[emitter]`: the lamp E.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmitterConfig {
    pub position_m: Vec3,
    /// The point the lamp's axis points at; default: the camera's `look_at_m`.
    pub aim_m: Option<Vec3>,
    #[serde(default = "default_power")]
    pub transmit_power_w: f64,
    /// Full beam divergence Phi of eq. 2, radians.
    #[serde(default = "default_divergence")]
    pub divergence_rad: f64,
    /// A_SL of eq. 1.
    #[serde(default = "one_f")]
    pub system_loss: f64,
}

/// `[reference]`: the reference photodiode and the threshold circuit (eq. 14).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceConfig {
    /// RPD position; default: the camera's position (it sits on the camera).
    pub position_m: Option<Vec3>,
    #[serde(default = "default_rpd_aperture")]
    pub aperture_m: f64,
    #[serde(default = "default_responsivity")]
    pub responsivity_a_per_w: f64,
    #[serde(default = "default_rpd_gain")]
    pub gain_v_per_a: f64,
    #[serde(default)]
    pub threshold_v: f64,
    #[serde(default = "default_ref_high")]
    pub amplitude_v: f64,
    #[serde(default)]
    pub jitter_s: f64,
    #[serde(default)]
    pub noise_v: f64,
}

/// `[camera]`: the pinhole camera R.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub position_m: Vec3,
    pub look_at_m: Vec3,
    #[serde(default = "default_up")]
    pub up: Vec3,
    #[serde(default = "default_width")]
    pub width: usize,
    #[serde(default = "default_height")]
    pub height: usize,
    #[serde(default = "default_focal")]
    pub focal_length_m: f64,
    #[serde(default = "default_pitch")]
    pub pixel_pitch_m: [f64; 2],
    /// Default: the sensor centre (width/2, height/2).
    pub principal_point_px: Option<[f64; 2]>,
    #[serde(default = "default_aperture")]
    pub aperture_m: f64,
}

/// `[sensor]`: the two-tap pixels and their noise (see [`crate::pixel`]).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    #[serde(default = "default_exposure")]
    pub exposure_s: f64,
    #[serde(default = "default_qe")]
    pub quantum_efficiency: f64,
    /// Default: 550 nm for OpenVLC and captures (white LED), 850 nm for LiFiMAX (IR LED).
    pub wavelength_m: Option<f64>,
    #[serde(default = "one_f")]
    pub electrons_per_dn: f64,
    #[serde(default = "default_black")]
    pub black_level_dn: f64,
    #[serde(default = "default_adc_bits")]
    pub adc_bits: u32,
    #[serde(default = "yes")]
    pub shot_noise: bool,
    #[serde(default = "default_read_noise")]
    pub read_noise_e: f64,
    /// Quantise to the ADC and clip at its full scale (saturation).
    #[serde(default = "yes")]
    pub quantize: bool,
}

impl Default for SensorConfig {
    fn default() -> Self {
        toml::from_str("").expect("all sensor keys have defaults")
    }
}

/// `[scene]`: scene-wide terms.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneWide {
    /// d_o of eq. 21: fixed path offset of cables and electronics, metres (may be negative).
    #[serde(default)]
    pub depth_offset_m: f64,
    /// Ambient irradiance on every surface, W/m^2 (unmodulated room light); 0 costs nothing.
    #[serde(default)]
    pub ambient_w_per_m2: f64,
}

/// One `[[object]]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum ObjectConfig {
    Plane {
        point_m: Vec3,
        normal: Vec3,
        #[serde(default = "default_rho")]
        reflectivity: f64,
    },
    Box {
        min_m: Vec3,
        max_m: Vec3,
        #[serde(default = "default_rho")]
        reflectivity: f64,
    },
    Boehler {
        center_m: Vec3,
        normal: Vec3,
        #[serde(default = "default_up")]
        up: Vec3,
        radius_m: f64,
        #[serde(default)]
        hub_radius_m: f64,
        spokes: u32,
        step_m: f64,
        #[serde(default = "default_rho")]
        reflectivity: f64,
    },
}

/// One `[[multipath]]` echo, added to every pixel that sees an object (eq. 12, K > 1):
/// a copy of the direct return delayed by `extra_path_m` and scaled by `relative_gain`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MultipathConfig {
    pub extra_path_m: f64,
    pub relative_gain: f64,
}

/// A whole scene file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneConfig {
    pub source: SourceConfig,
    pub emitter: EmitterConfig,
    #[serde(default = "default_reference")]
    pub reference: ReferenceConfig,
    pub camera: CameraConfig,
    #[serde(default)]
    pub sensor: SensorConfig,
    #[serde(default)]
    pub scene: SceneWide,
    #[serde(default)]
    pub object: Vec<ObjectConfig>,
    #[serde(default)]
    pub multipath: Vec<MultipathConfig>,
    /// Directory of the scene file, for relative paths.
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// The file this scene came from and its text, for located errors found later.
    #[serde(skip)]
    pub origin: (PathBuf, String),
}

fn one() -> u64 {
    1
}
fn one_f() -> f64 {
    1.0
}
fn yes() -> bool {
    true
}
fn default_power() -> f64 {
    3e-3
}
fn default_divergence() -> f64 {
    120f64.to_radians()
}
fn default_rpd_aperture() -> f64 {
    0.8e-3
}
fn default_responsivity() -> f64 {
    0.5
}
/// Transimpedance and amplifier gain of the RPD chain: puts about +-1 V at the threshold
/// input for the paper's 3 mW lamp 26 cm from the RPD.
fn default_rpd_gain() -> f64 {
    1.5e8
}
fn default_ref_high() -> f64 {
    crate::threshold::REFERENCE_HIGH_V
}
fn default_reference() -> ReferenceConfig {
    toml::from_str("").expect("all reference keys have defaults")
}
fn default_up() -> Vec3 {
    Vec3::new(0.0, 1.0, 0.0)
}
fn default_width() -> usize {
    640
}
fn default_height() -> usize {
    240
}
fn default_focal() -> f64 {
    0.025
}
fn default_pitch() -> [f64; 2] {
    [10e-6, 10e-6]
}
fn default_aperture() -> f64 {
    0.025 / 1.4
}
fn default_exposure() -> f64 {
    5e-3
}
fn default_qe() -> f64 {
    0.5
}
fn default_black() -> f64 {
    64.0
}
fn default_adc_bits() -> u32 {
    12
}
fn default_read_noise() -> f64 {
    5.0
}
fn default_rho() -> f64 {
    0.8
}

/// Where a key sits in the source text, for error messages: `table` is the table name,
/// `index` the occurrence for arrays of tables, `key` the key (empty for the header).
pub fn locate(text: &str, table: &str, index: usize, key: &str) -> usize {
    let mut current: Option<(String, usize)> = None;
    let mut counts = std::collections::HashMap::<String, usize>::new();
    let mut header_line = 1;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if let Some(name) = line.strip_prefix("[[").and_then(|l| l.split("]]").next()) {
            let name = name.trim().to_string();
            let c = counts.entry(name.clone()).or_insert(0);
            current = Some((name, *c));
            *c += 1;
        } else if let Some(name) = line.strip_prefix('[').and_then(|l| l.split(']').next()) {
            current = Some((name.trim().to_string(), 0));
        } else if let Some((t, idx)) = &current {
            if t == table && *idx == index && !key.is_empty() {
                let k = line
                    .split('=')
                    .next()
                    .unwrap_or("")
                    .trim()
                    .trim_matches('"');
                if k == key && line.contains('=') {
                    return i + 1;
                }
            }
            continue;
        } else {
            continue;
        }
        if let Some((t, idx)) = &current {
            if t == table && *idx == index {
                header_line = i + 1;
            }
        }
    }
    header_line
}

/// Collects range checks against the source text.
struct Checker<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Checker<'_> {
    fn fail(
        &self,
        table: &str,
        index: usize,
        key: &str,
        value: String,
        allowed: &str,
    ) -> SceneError {
        SceneError::Invalid {
            path: self.path.to_owned(),
            line: locate(self.text, table, index, key),
            key: if table.is_empty() {
                key.to_string()
            } else {
                format!("{table}.{key}")
            },
            value,
            allowed: allowed.to_string(),
        }
    }

    /// `v` must be finite and within [lo, hi] (with `open_lo`, strictly above lo).
    fn range(
        &self,
        (table, index, key): (&str, usize, &str),
        v: f64,
        lo: f64,
        hi: f64,
        open_lo: bool,
    ) -> Result<(), SceneError> {
        let ok = v.is_finite() && if open_lo { v > lo } else { v >= lo } && v <= hi;
        if ok {
            return Ok(());
        }
        let lb = if open_lo { "(" } else { "[" };
        Err(self.fail(
            table,
            index,
            key,
            format!("{v}"),
            &format!("allowed: a finite number in {lb}{lo:e}, {hi:e}]"),
        ))
    }

    /// `v` must be an integer within [lo, hi].
    fn int_range<T: PartialOrd + std::fmt::Display>(
        &self,
        (table, index, key): (&str, usize, &str),
        v: T,
        lo: T,
        hi: T,
    ) -> Result<(), SceneError> {
        if v >= lo && v <= hi {
            return Ok(());
        }
        Err(self.fail(
            table,
            index,
            key,
            v.to_string(),
            &format!("allowed: an integer in [{lo}, {hi}]"),
        ))
    }

    fn finite_vec(&self, table: &str, index: usize, key: &str, v: Vec3) -> Result<(), SceneError> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(self.fail(
                table,
                index,
                key,
                format!("{v:?}"),
                "allowed: three finite numbers",
            ))
        }
    }

    fn direction(&self, table: &str, index: usize, key: &str, v: Vec3) -> Result<(), SceneError> {
        if v.unit().is_some() {
            Ok(())
        } else {
            Err(self.fail(
                table,
                index,
                key,
                format!("[{}, {}, {}]", v.x, v.y, v.z),
                "allowed: a non-zero, finite direction",
            ))
        }
    }
}

impl SceneConfig {
    /// Read and validate the scene file at `path`.
    pub fn load(path: &Path) -> Result<SceneConfig, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io {
            path: path.to_owned(),
            source,
        })?;
        let mut cfg = SceneConfig::parse(&text, path)?;
        cfg.base_dir = path.parent().map(Path::to_owned).unwrap_or_default();
        Ok(cfg)
    }

    /// Parse and validate scene text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<SceneConfig, SceneError> {
        let mut cfg: SceneConfig = toml::from_str(text).map_err(|e| SceneError::Parse {
            path: path.to_owned(),
            message: e.to_string().trim_end().replace("TOML parse error at ", ""),
        })?;
        cfg.validate(&Checker { path, text })?;
        cfg.origin = (path.to_owned(), text.to_owned());
        Ok(cfg)
    }

    /// An error about `table.key` (entry `index`) located in this scene's file.
    pub fn invalid(
        &self,
        table: &str,
        index: usize,
        key: &str,
        value: String,
        allowed: &str,
    ) -> SceneError {
        Checker {
            path: &self.origin.0,
            text: &self.origin.1,
        }
        .fail(table, index, key, value, allowed)
    }

    fn validate(&self, c: &Checker) -> Result<(), SceneError> {
        let s = &self.source;
        let only = |key: &str, present: bool, kind: &str| -> Result<(), SceneError> {
            if present {
                Err(c.fail(
                    "source",
                    0,
                    key,
                    "given".into(),
                    &format!("allowed only with kind = \"{kind}\""),
                ))
            } else {
                Ok(())
            }
        };
        if s.kind != SourceKind::Openvlc {
            only("bit_rate_hz", s.bit_rate_hz.is_some(), "openvlc")?;
            only("samples_per_bit", s.samples_per_bit.is_some(), "openvlc")?;
            only("bits", s.bits.is_some(), "openvlc")?;
        }
        if s.kind != SourceKind::Lifimax {
            only("symbol_rate_hz", s.symbol_rate_hz.is_some(), "lifimax")?;
            only("carrier_hz", s.carrier_hz.is_some(), "lifimax")?;
            only("rolloff", s.rolloff.is_some(), "lifimax")?;
            only("qam_order", s.qam_order.is_some(), "lifimax")?;
            only(
                "samples_per_symbol",
                s.samples_per_symbol.is_some(),
                "lifimax",
            )?;
            only("symbols", s.symbols.is_some(), "lifimax")?;
            only("modulation_index", s.modulation_index.is_some(), "lifimax")?;
        }
        if s.kind == SourceKind::Csv && s.path.is_none() {
            return Err(c.fail(
                "source",
                0,
                "path",
                "missing".into(),
                "required with kind = \"csv\"",
            ));
        }
        if s.kind != SourceKind::Csv {
            only("path", s.path.is_some(), "csv")?;
        }
        if let Some(t) = s.led_tau_s {
            c.range(("source", 0, "led_tau_s"), t, 0.0, 1.0, true)?;
        }
        if let Some(v) = s.bit_rate_hz {
            c.range(("source", 0, "bit_rate_hz"), v, 1.0, 1e10, false)?;
        }
        if let Some(v) = s.samples_per_bit {
            if !(2..=100_000).contains(&v) || v % 2 != 0 {
                return Err(c.fail(
                    "source",
                    0,
                    "samples_per_bit",
                    v.to_string(),
                    "allowed: an even integer in [2, 100000]",
                ));
            }
        }
        if let Some(v) = s.bits {
            c.int_range(("source", 0, "bits"), v, 8, 1_000_000)?;
        }
        if let Some(v) = s.symbol_rate_hz {
            c.range(("source", 0, "symbol_rate_hz"), v, 1.0, 1e10, false)?;
        }
        if let Some(v) = s.carrier_hz {
            c.range(("source", 0, "carrier_hz"), v, 0.0, 1e11, false)?;
        }
        if let Some(v) = s.rolloff {
            c.range(("source", 0, "rolloff"), v, 0.0, 1.0, false)?;
        }
        if let Some(v) = s.modulation_index {
            c.range(("source", 0, "modulation_index"), v, 0.0, 10.0, false)?;
        }
        if let Some(q) = s.qam_order {
            if ![4, 16, 64, 256].contains(&q) {
                return Err(c.fail(
                    "source",
                    0,
                    "qam_order",
                    q.to_string(),
                    "allowed: 4, 16, 64 or 256",
                ));
            }
        }
        if let Some(v) = s.samples_per_symbol {
            c.int_range(("source", 0, "samples_per_symbol"), v, 4, 100_000)?;
        }
        if let Some(v) = s.symbols {
            c.int_range(("source", 0, "symbols"), v, 16, 1_000_000)?;
        }

        let e = &self.emitter;
        c.finite_vec("emitter", 0, "position_m", e.position_m)?;
        c.range(
            ("emitter", 0, "transmit_power_w"),
            e.transmit_power_w,
            0.0,
            1e4,
            false,
        )?;
        c.range(
            ("emitter", 0, "divergence_rad"),
            e.divergence_rad,
            0.0,
            std::f64::consts::PI,
            true,
        )?;
        c.range(("emitter", 0, "system_loss"), e.system_loss, 0.0, 1.0, true)?;
        let aim = e.aim_m.unwrap_or(self.camera.look_at_m);
        c.direction("emitter", 0, "aim_m", aim - e.position_m)?;

        let r = &self.reference;
        if let Some(p) = r.position_m {
            c.finite_vec("reference", 0, "position_m", p)?;
        }
        c.range(("reference", 0, "aperture_m"), r.aperture_m, 0.0, 1.0, true)?;
        c.range(
            ("reference", 0, "responsivity_a_per_w"),
            r.responsivity_a_per_w,
            0.0,
            10.0,
            true,
        )?;
        c.range(
            ("reference", 0, "gain_v_per_a"),
            r.gain_v_per_a,
            0.0,
            1e12,
            true,
        )?;
        let (lo, hi) = crate::threshold::THRESHOLD_RANGE_V;
        c.range(
            ("reference", 0, "threshold_v"),
            r.threshold_v,
            lo,
            hi,
            false,
        )?;
        c.range(
            ("reference", 0, "amplitude_v"),
            r.amplitude_v,
            0.0,
            10.0,
            true,
        )?;
        c.range(("reference", 0, "jitter_s"), r.jitter_s, 0.0, 1e-6, false)?;
        c.range(("reference", 0, "noise_v"), r.noise_v, 0.0, 10.0, false)?;

        let k = &self.camera;
        c.finite_vec("camera", 0, "position_m", k.position_m)?;
        c.finite_vec("camera", 0, "look_at_m", k.look_at_m)?;
        c.direction("camera", 0, "look_at_m", k.look_at_m - k.position_m)?;
        c.direction("camera", 0, "up", k.up)?;
        if Camera::axes_looking_at(k.position_m, k.look_at_m, k.up).is_none() {
            return Err(c.fail(
                "camera",
                0,
                "up",
                format!("{:?}", k.up),
                "allowed: a direction not parallel to the view direction",
            ));
        }
        for (key, v) in [("width", k.width), ("height", k.height)] {
            c.int_range(("camera", 0, key), v, 1, 8192)?;
        }
        c.range(
            ("camera", 0, "focal_length_m"),
            k.focal_length_m,
            0.0,
            10.0,
            true,
        )?;
        c.range(
            ("camera", 0, "pixel_pitch_m"),
            k.pixel_pitch_m[0],
            0.0,
            1e-3,
            true,
        )?;
        c.range(
            ("camera", 0, "pixel_pitch_m"),
            k.pixel_pitch_m[1],
            0.0,
            1e-3,
            true,
        )?;
        if let Some([cx, cy]) = k.principal_point_px {
            c.range(("camera", 0, "principal_point_px"), cx, -1e5, 1e5, false)?;
            c.range(("camera", 0, "principal_point_px"), cy, -1e5, 1e5, false)?;
        }
        c.range(("camera", 0, "aperture_m"), k.aperture_m, 0.0, 10.0, true)?;

        let n = &self.sensor;
        c.range(("sensor", 0, "exposure_s"), n.exposure_s, 0.0, 10.0, true)?;
        c.range(
            ("sensor", 0, "quantum_efficiency"),
            n.quantum_efficiency,
            0.0,
            1.0,
            true,
        )?;
        if let Some(w) = n.wavelength_m {
            c.range(("sensor", 0, "wavelength_m"), w, 100e-9, 20e-6, false)?;
        }
        c.range(
            ("sensor", 0, "electrons_per_dn"),
            n.electrons_per_dn,
            0.0,
            1e6,
            true,
        )?;
        c.int_range(("sensor", 0, "adc_bits"), n.adc_bits, 1, 16)?;
        let full = ((1u64 << n.adc_bits) - 1) as f64;
        c.range(
            ("sensor", 0, "black_level_dn"),
            n.black_level_dn,
            0.0,
            full,
            false,
        )?;
        c.range(
            ("sensor", 0, "read_noise_e"),
            n.read_noise_e,
            0.0,
            1e6,
            false,
        )?;

        c.range(
            ("scene", 0, "depth_offset_m"),
            self.scene.depth_offset_m,
            -1e4,
            1e4,
            false,
        )?;
        c.range(
            ("scene", 0, "ambient_w_per_m2"),
            self.scene.ambient_w_per_m2,
            0.0,
            1e4,
            false,
        )?;

        for (i, o) in self.object.iter().enumerate() {
            match o {
                ObjectConfig::Plane {
                    point_m,
                    normal,
                    reflectivity,
                } => {
                    c.finite_vec("object", i, "point_m", *point_m)?;
                    c.direction("object", i, "normal", *normal)?;
                    c.range(
                        ("object", i, "reflectivity"),
                        *reflectivity,
                        0.0,
                        1.0,
                        false,
                    )?;
                }
                ObjectConfig::Box {
                    min_m,
                    max_m,
                    reflectivity,
                } => {
                    c.finite_vec("object", i, "min_m", *min_m)?;
                    c.finite_vec("object", i, "max_m", *max_m)?;
                    if !(min_m.x < max_m.x && min_m.y < max_m.y && min_m.z < max_m.z) {
                        return Err(c.fail(
                            "object",
                            i,
                            "max_m",
                            format!("{max_m:?}"),
                            "allowed: every coordinate above min_m's",
                        ));
                    }
                    c.range(
                        ("object", i, "reflectivity"),
                        *reflectivity,
                        0.0,
                        1.0,
                        false,
                    )?;
                }
                ObjectConfig::Boehler {
                    center_m,
                    normal,
                    up,
                    radius_m,
                    hub_radius_m,
                    spokes,
                    step_m,
                    reflectivity,
                } => {
                    c.finite_vec("object", i, "center_m", *center_m)?;
                    c.direction("object", i, "normal", *normal)?;
                    c.direction("object", i, "up", *up)?;
                    let nn = normal.unit().unwrap_or_default();
                    if (*up - nn * up.dot(nn)).unit().is_none() {
                        return Err(c.fail(
                            "object",
                            i,
                            "up",
                            format!("{up:?}"),
                            "allowed: a direction not parallel to the normal",
                        ));
                    }
                    c.range(("object", i, "radius_m"), *radius_m, 0.0, 100.0, true)?;
                    c.range(
                        ("object", i, "hub_radius_m"),
                        *hub_radius_m,
                        0.0,
                        *radius_m,
                        false,
                    )?;
                    c.int_range(("object", i, "spokes"), *spokes, 2, 360)?;
                    c.range(("object", i, "step_m"), *step_m, 0.0, 100.0, true)?;
                    c.range(
                        ("object", i, "reflectivity"),
                        *reflectivity,
                        0.0,
                        1.0,
                        false,
                    )?;
                }
            }
        }
        for (i, m) in self.multipath.iter().enumerate() {
            c.range(
                ("multipath", i, "extra_path_m"),
                m.extra_path_m,
                0.0,
                1e4,
                true,
            )?;
            c.range(
                ("multipath", i, "relative_gain"),
                m.relative_gain,
                0.0,
                10.0,
                false,
            )?;
        }
        Ok(())
    }

    /// The camera the scene describes.
    pub fn camera(&self) -> Camera {
        let k = &self.camera;
        Camera {
            position: k.position_m,
            axes: Camera::axes_looking_at(k.position_m, k.look_at_m, k.up).expect("validated"),
            width: k.width,
            height: k.height,
            focal_length: k.focal_length_m,
            pitch: (k.pixel_pitch_m[0], k.pixel_pitch_m[1]),
            principal_point: k
                .principal_point_px
                .map_or((k.width as f64 / 2.0, k.height as f64 / 2.0), |p| {
                    (p[0], p[1])
                }),
            aperture_diameter: k.aperture_m,
        }
    }

    /// The objects as primitives, directions normalised.
    pub fn primitives(&self) -> Vec<Primitive> {
        let unit = |v: Vec3| v.unit().expect("validated");
        self.object
            .iter()
            .map(|o| match o {
                ObjectConfig::Plane {
                    point_m,
                    normal,
                    reflectivity,
                } => Primitive::Plane(Plane {
                    point: *point_m,
                    normal: unit(*normal),
                    reflectivity: *reflectivity,
                }),
                ObjectConfig::Box {
                    min_m,
                    max_m,
                    reflectivity,
                } => Primitive::Box(BoxShape {
                    min: *min_m,
                    max: *max_m,
                    reflectivity: *reflectivity,
                }),
                ObjectConfig::Boehler {
                    center_m,
                    normal,
                    up,
                    radius_m,
                    hub_radius_m,
                    spokes,
                    step_m,
                    reflectivity,
                } => Primitive::Boehler(BoehlerStar {
                    center: *center_m,
                    normal: unit(*normal),
                    up: unit(*up),
                    radius: *radius_m,
                    hub_radius: *hub_radius_m,
                    spokes: *spokes,
                    step: *step_m,
                    reflectivity: *reflectivity,
                }),
            })
            .collect()
    }

    /// Where the RPD is: its own position or the camera's.
    pub fn rpd_position(&self) -> Vec3 {
        self.reference.position_m.unwrap_or(self.camera.position_m)
    }

    /// Where the lamp points.
    pub fn emitter_aim(&self) -> Vec3 {
        self.emitter.aim_m.unwrap_or(self.camera.look_at_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
[source]
kind = "openvlc"

[emitter]
position_m = [0.05, 0.473, 0.563]

[camera]
position_m = [0.07, 0.215, 0.60]
look_at_m = [0.07, 0.215, 0.85]

[[object]]
kind = "plane"
point_m = [0, 0, 1.0]
normal = [0, 0, -1]
"#;

    #[test]
    fn minimal_scene_takes_the_documented_defaults() {
        let s = SceneConfig::parse(MINIMAL, Path::new("m.toml")).unwrap();
        assert_eq!(s.camera.width, 640);
        assert_eq!(s.camera.height, 240);
        assert_eq!(s.camera.focal_length_m, 0.025);
        assert_eq!(s.sensor.adc_bits, 12);
        assert_eq!(s.reference.threshold_v, 0.0);
        assert_eq!(s.camera().principal_point, (320.0, 120.0));
        assert_eq!(s.rpd_position(), s.camera.position_m);
    }

    #[test]
    fn unknown_key_names_file_line_and_allowed_keys() {
        let text = MINIMAL.replace("look_at_m", "look_at_m = [0.07, 0.215, 0.85]\nzoom = 2\n#");
        let e = SceneConfig::parse(&text, Path::new("bad.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("bad.toml: line 11"), "{e}");
        assert!(
            e.contains("unknown field `zoom`") && e.contains("focal_length_m"),
            "{e}"
        );
    }

    #[test]
    fn out_of_range_value_names_line_key_and_range() {
        let text = MINIMAL.replace("[camera]", "[reference]\nthreshold_v = 2.0\n\n[camera]");
        let e = SceneConfig::parse(&text, Path::new("t.toml")).unwrap_err();
        assert_eq!(e.kind(), "invalid");
        let e = e.to_string();
        assert!(
            e.starts_with("t.toml:9: `reference.threshold_v` = 2"),
            "{e}"
        );
        assert!(e.contains("[-1.5e0, 1.5e0]"), "{e}");
    }

    #[test]
    fn integer_keys_outside_their_range_name_line_key_and_range() {
        let cases = [
            (
                "[camera]",
                "[camera]\nwidth = 0",
                "width",
                "camera.width",
                "[1, 8192]",
            ),
            (
                "[camera]",
                "[camera]\nwidth = 8193",
                "width",
                "camera.width",
                "[1, 8192]",
            ),
            (
                "kind = \"openvlc\"",
                "kind = \"openvlc\"\nbits = 7",
                "bits",
                "source.bits",
                "[8, 1000000]",
            ),
            (
                "[camera]",
                "[sensor]\nadc_bits = 17\n\n[camera]",
                "adc_bits",
                "sensor.adc_bits",
                "[1, 16]",
            ),
        ];
        for (from, to, key, full, allowed) in cases {
            let text = MINIMAL.replace(from, to);
            let line = 1 + text.lines().position(|l| l.starts_with(key)).unwrap();
            let e = SceneConfig::parse(&text, Path::new("i.toml")).unwrap_err();
            assert_eq!(e.kind(), "invalid");
            let e = e.to_string();
            assert!(e.starts_with(&format!("i.toml:{line}: `{full}` = ")), "{e}");
            assert!(e.contains(&format!("an integer in {allowed}")), "{e}");
        }
        // The ends of each range are allowed.
        for (from, to) in [
            ("[camera]", "[camera]\nwidth = 1\nheight = 1"),
            ("kind = \"openvlc\"", "kind = \"openvlc\"\nbits = 8"),
            ("[camera]", "[sensor]\nadc_bits = 16\n\n[camera]"),
        ] {
            let text = MINIMAL.replace(from, to);
            SceneConfig::parse(&text, Path::new("i.toml")).unwrap();
        }
    }

    #[test]
    fn errors_in_arrays_of_tables_point_at_the_right_entry() {
        let text = format!(
            "{MINIMAL}\n[[object]]\nkind = \"plane\"\npoint_m = [0, 0, 2.0]\nnormal = [0, 0, 0]\n"
        );
        let e = SceneConfig::parse(&text, Path::new("o.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("o.toml:20: `object.normal`"), "{e}");
    }

    #[test]
    fn source_keys_must_match_the_kind() {
        let text = MINIMAL.replace("kind = \"openvlc\"", "kind = \"openvlc\"\ncarrier_hz = 5e7");
        let e = SceneConfig::parse(&text, Path::new("k.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("source.carrier_hz") && e.contains("lifimax"),
            "{e}"
        );
        let text = MINIMAL.replace("kind = \"openvlc\"", "kind = \"csv\"");
        let e = SceneConfig::parse(&text, Path::new("k.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("source.path") && e.contains("required"), "{e}");
    }
}
