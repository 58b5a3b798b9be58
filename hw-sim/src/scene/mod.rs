//! Scene files: the bench described in TOML (`config/scenes/*.toml`).
//!
//! A scene names the light source, the emitter, the reference photodiode and threshold,
//! the camera and its sensor, the objects in view, optional extra echoes (K > 1, eq. 12),
//! ambient light and the fixed depth offset d_o. Every length is in metres, every time in
//! seconds. Unknown keys are errors; every value is range-checked, and an error names the
//! file, the line, the key and the allowed range. See `docs/scene-format.md`.

use crate::camera::Camera;
use crate::primitives::{BoehlerStar, BoxShape, Plane, Primitive};
use checker::Checker;
use pptof_base::geometry::Vec3;
use serde::Deserialize;
use std::path::{Path, PathBuf};

mod checker;
#[cfg(test)]
mod tests;
mod validate;

pub use pptof_base::toml_lines::locate;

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
    /// Each pixel integrates N x N sub-rays of its footprint, each with its own path and
    /// shadowing, so a pixel across a depth edge sees both sides ("mixed"); 1 traces the
    /// pixel's centre only.
    #[serde(default = "one_usize")]
    pub subpixels: usize,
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
        /// The object's velocity, m/s: it is where the file puts it at the scene's epoch
        /// and moves in a straight line from there ([`SceneConfig::primitives_at`]).
        #[serde(default)]
        velocity_m_per_s: Option<Vec3>,
    },
    Box {
        min_m: Vec3,
        max_m: Vec3,
        #[serde(default = "default_rho")]
        reflectivity: f64,
        /// The object's velocity, m/s: it is where the file puts it at the scene's epoch
        /// and moves in a straight line from there ([`SceneConfig::primitives_at`]).
        #[serde(default)]
        velocity_m_per_s: Option<Vec3>,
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
        /// The object's velocity, m/s: it is where the file puts it at the scene's epoch
        /// and moves in a straight line from there ([`SceneConfig::primitives_at`]).
        #[serde(default)]
        velocity_m_per_s: Option<Vec3>,
    },
}

impl ObjectConfig {
    /// The object's velocity, m/s (None: it stays).
    pub fn velocity(&self) -> Option<Vec3> {
        match self {
            ObjectConfig::Plane {
                velocity_m_per_s, ..
            }
            | ObjectConfig::Box {
                velocity_m_per_s, ..
            }
            | ObjectConfig::Boehler {
                velocity_m_per_s, ..
            } => *velocity_m_per_s,
        }
    }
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
fn one_usize() -> usize {
    1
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
        self.primitives_at(0.0)
    }

    /// Whether any object moves.
    pub fn moving(&self) -> bool {
        self.object.iter().any(|o| o.velocity().is_some())
    }

    /// The objects `t_s` seconds after the scene's epoch: each moved by its velocity times
    /// `t_s` (a translation; shapes and orientations stay).
    pub fn primitives_at(&self, t_s: f64) -> Vec<Primitive> {
        let unit = |v: Vec3| v.unit().expect("validated");
        self.object
            .iter()
            .map(|o| {
                let moved = o.velocity().unwrap_or_default() * t_s;
                (o, moved)
            })
            .map(|(o, moved)| match o {
                ObjectConfig::Plane {
                    point_m,
                    normal,
                    reflectivity,
                    ..
                } => Primitive::Plane(Plane {
                    point: *point_m + moved,
                    normal: unit(*normal),
                    reflectivity: *reflectivity,
                }),
                ObjectConfig::Box {
                    min_m,
                    max_m,
                    reflectivity,
                    ..
                } => Primitive::Box(BoxShape {
                    min: *min_m + moved,
                    max: *max_m + moved,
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
                    ..
                } => Primitive::Boehler(BoehlerStar {
                    center: *center_m + moved,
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
