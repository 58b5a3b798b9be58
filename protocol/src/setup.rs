//! How a depth stage is set up (the `setup` command's result, and what a recording
//! stores so a replay is the same stage): the estimator and its tests, the reference, the
//! noise, the geometry.

use crate::camera_info::CameraInfo;
use crate::wire::NoiseModel;
use pptof_base::lens::Lens;
use serde::{Deserialize, Serialize};

/// The estimator the stage runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StageEstimator {
    Ml,
    Paper,
}

/// How the stage is set up: what a recording stores so a replay is the same stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Setup {
    pub estimator: StageEstimator,
    /// true: offset b fixed at 0 (`--offset zero`).
    pub zero_offset: bool,
    /// The reference curve, [lag s, value] rows.
    pub reference: Vec<[f64; 2]>,
    /// The scene file's text (bench geometry), if depth is placed in 3-D.
    pub scene_toml: Option<String>,
    /// Depth offset d_o, m.
    pub depth_offset_m: f64,
    /// Threads per frame.
    pub threads: usize,
    /// The sensor's noise model, each pixel's sigma from its A + B; None: each pixel's
    /// fit residual. (Recordings made before it existed replay with the residual.)
    #[serde(default)]
    pub noise: Option<NoiseModel>,
    /// Detection's false-alarm rate per pixel (pptof's `depth::noise`): of the light
    /// test with the noise model, of the correlation test without it.
    #[serde(default = "default_false_alarm")]
    pub false_alarm: f64,
    /// With the noise model, the rate at which a pixel lit only by unmodulated (ambient)
    /// light passes the correlation test.
    #[serde(default = "default_false_alarm")]
    pub modulation_false_alarm: f64,
    /// The fit test for mixed pixels with the noise model: its rate of flagging a pixel
    /// with one echo; None: no test.
    #[serde(default)]
    pub mixed_false_alarm: Option<f64>,
    /// The steady-light test (pptof's `depth::steady_light`, code 8) with the noise
    /// model: its rate of marking a pixel whose light held; None: no test (and what
    /// recordings made before it replay with).
    #[serde(default)]
    pub steady_light_false_alarm: Option<f64>,
    /// The distant-hypothesis test (pptof's `depth::ml`, code 10 "ambiguous"): the rate at
    /// which a surface at another lobe's delay passes as valid; None: no test (and what
    /// recordings made before it replay with).
    #[serde(default)]
    pub ambiguity_false_alarm: Option<f64>,
    /// The multipath bound (pptof's `MlParams::multipath_rate`): the rate at
    /// which a pixel's returns spread beyond its bound; None: no bound (and what
    /// recordings made before it replay with).
    #[serde(default)]
    pub multipath_rate: Option<f64>,
    /// The z-depths of the nearest and farthest surfaces the camera can see, m: the test
    /// considers only the paths they can produce (with the bench geometry); None: from the
    /// camera itself to every lag the reference covers.
    #[serde(default)]
    pub surfaces_m: Option<[f64; 2]>,
    /// The pixel mask as runs: lengths of alternating needed and not-needed pixels, row
    /// major, starting with needed ones (pptof's `stage::mask_runs`); None: every pixel.
    #[serde(default)]
    pub mask_runs: Option<Vec<u32>>,
    /// The camera's intrinsics (camera_info), from the scene file's camera; the stage does
    /// not use them, clients do (the Python package's `Frame.points()`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_info: Option<CameraInfo>,
    /// The camera's calibrated lens, replacing the scene's pinhole (a Royale camera's).
    #[serde(default)]
    pub lens: Option<Lens>,
}

/// The false-alarm rate of a setup that names none.
pub fn default_false_alarm() -> f64 {
    1e-6
}
