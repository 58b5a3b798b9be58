//! The depth stage's setup from the config: the reference curve (calibrated, or the
//! simulated world's own; none yet where the configured file does not exist: the daemon
//! starts uncalibrated, `super::calibration`), the bench geometry, the estimator; and the
//! sample delays that can see the configured depth range (scene economy).

use super::config::{
    AmbiguityTest, Config, EstimatorName, MixedTest, MultipathMode, OffsetMode, SteadyLightTest,
};
use super::DaemonError;
use crate::depth::reference::{correlation_rows, default_lag_grid};
use crate::io::npy::Dtype;
use crate::stage::{mask_runs, Stage};
use pptof_protocol::setup::{Setup, StageEstimator};

/// The stage's setup from the config (and the simulated world's own curve on the sim); its
/// reference is empty where `[calibration] reference` names a file not written yet.
pub(super) fn stage_setup(
    cfg: &Config,
    world: Option<&hw_sim::world::World>,
    lens: Option<&pptof_base::lens::Lens>,
) -> Result<Setup, DaemonError> {
    let reference: Vec<[f64; 2]> = match (&cfg.calibration.reference, world) {
        (Some(p), _) if !p.exists() => Vec::new(),
        (Some(p), _) => {
            let a = crate::io::npy::read(p)
                .map_err(|e| DaemonError::Setup(format!("[calibration] reference {e}")))?;
            if a.shape.len() != 2 || a.shape[1] != 2 {
                return Err(DaemonError::Setup(format!(
                    "[calibration] reference {}: shape {:?}; allowed: N x 2 (lag s, value)",
                    p.display(),
                    a.shape
                )));
            }
            a.data.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
        }
        (None, Some(w)) => {
            let grid = default_lag_grid(w.source.default_window());
            correlation_rows(&w.correlation.table(grid.0, grid.1, grid.2).values, grid)
                .chunks_exact(2)
                .map(|c| [c[0], c[1]])
                .collect()
        }
        (None, None) => unreachable!("checked: a real bench has a reference"),
    };
    let (scene_toml, scene_d_o, camera, camera_info) = match &cfg.scene.file {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| DaemonError::Scene(format!("{}: {e}", p.display())))?;
            let parsed = hw_sim::scene::SceneConfig::parse(&text, p)
                .map_err(|e| DaemonError::Scene(e.to_string()))?;
            let size = (parsed.camera.width, parsed.camera.height);
            // A camera's own lens (Royale's) replaces the scene's pinhole.
            let info = match lens {
                Some(l) => pptof_protocol::camera_info::CameraInfo::from_lens(size.0, size.1, l),
                None => crate::depth::intrinsics::from_scene(&parsed),
            };
            (
                Some(text),
                parsed.scene.depth_offset_m,
                Some(size),
                Some(info),
            )
        }
        None => (None, 0.0, None, None),
    };
    Ok(Setup {
        estimator: match cfg.depth.estimator {
            EstimatorName::Ml => StageEstimator::Ml,
            EstimatorName::Paper => StageEstimator::Paper,
        },
        zero_offset: cfg.depth.offset == OffsetMode::Zero,
        reference,
        scene_toml,
        depth_offset_m: match (cfg.calibration.depth_offset_m, &cfg.calibration.reference) {
            (Some(d_o), _) => d_o,
            (None, Some(p)) if p.exists() => super::calibration::read_offset(p)
                .map_err(|e| DaemonError::Setup(format!("[calibration] reference's d_o {e}")))?
                .unwrap_or(scene_d_o),
            _ => scene_d_o,
        },
        threads: cfg.depth.threads,
        noise: cfg.noise_model.map(Into::into),
        false_alarm: cfg.depth.false_alarm,
        modulation_false_alarm: cfg
            .depth
            .modulation_false_alarm
            .unwrap_or(cfg.depth.false_alarm),
        mixed_false_alarm: match cfg.depth.mixed {
            MixedTest::Fit => Some(cfg.depth.mixed_false_alarm),
            MixedTest::Off => None,
        },
        steady_light_false_alarm: match cfg.depth.steady_light {
            SteadyLightTest::Test => Some(cfg.depth.mixed_false_alarm),
            SteadyLightTest::Off => None,
        },
        ambiguity_false_alarm: match cfg.depth.ambiguity {
            AmbiguityTest::Test => Some(cfg.depth.ambiguity_false_alarm),
            AmbiguityTest::Off => None,
        },
        multipath_rate: match cfg.depth.multipath {
            MultipathMode::Bound => Some(cfg.depth.multipath_rate),
            MultipathMode::Off => None,
        },
        surfaces_m: cfg.depth.surfaces_m,
        mask_runs: match &cfg.depth.mask {
            Some(p) => Some(mask_runs(&read_mask(p, camera)?)),
            None => None,
        },
        camera_info,
        lens: lens.cloned(),
    })
}

/// `[depth] mask`: true where the pixel is needed. An NPY of uint8 or uint16, or a PNG of
/// 8- or 16-bit grayscale, H x W (the camera's size when a scene gives it), nonzero where
/// needed; every refusal names the file.
pub(super) fn read_mask(
    path: &std::path::Path,
    camera: Option<(usize, usize)>,
) -> Result<Vec<bool>, DaemonError> {
    let bad = |m: String| DaemonError::Setup(format!("[depth] mask {}: {m}", path.display()));
    let is_png = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    let (w, h, needed) = if is_png {
        let img = image::open(path).map_err(|e| bad(e.to_string()))?;
        if img.color().channel_count() != 1 {
            return Err(bad(format!(
                "{:?}; allowed: an 8- or 16-bit grayscale PNG",
                img.color()
            )));
        }
        let g = img.to_luma16();
        let needed = g.pixels().map(|p| p.0[0] != 0).collect();
        (g.width() as usize, g.height() as usize, needed)
    } else {
        let a = crate::io::npy::read(path).map_err(|e| bad(e.to_string()))?;
        let [h, w] = a.shape[..] else {
            return Err(bad(format!("shape {:?}; allowed: H x W", a.shape)));
        };
        if !matches!(a.dtype, Dtype::U8 | Dtype::U16) {
            return Err(bad(format!(
                "dtype {}; allowed: uint8 or uint16",
                a.dtype.name()
            )));
        }
        (w, h, a.data.iter().map(|&v| v != 0.0).collect())
    };
    if let Some((cw, ch)) = camera {
        if (w, h) != (cw, ch) {
            return Err(bad(format!(
                "{w} x {h} pixels; allowed: the camera's {cw} x {ch}"
            )));
        }
    }
    Ok(needed)
}

/// The line of `[sweeps] start` in the config file (0 if it cannot be read).
pub(super) fn locate_start(cfg: &Config) -> usize {
    std::fs::read_to_string(&cfg.origin)
        .map(|t| pptof_base::toml_lines::locate(&t, "sweeps", 0, "start"))
        .unwrap_or(0)
}

/// The sample delays that can see the depth range of interest: the peak of
/// m(s) = a C(s - tau) + b sits at s = tau + x_peak, and a delay more than one main-lobe
/// width from every such peak sees no more than the lobe's tail.
pub(super) fn window_of_interest(cfg: &Config, stage: &Stage) -> Option<(f64, f64)> {
    let [near, far] = cfg.depth.range_m?;
    let p = stage.placement()?;
    let (lo, hi) = p.path_bounds(near, far);
    let c = pptof_base::units::SPEED_OF_LIGHT;
    let r = stage.reference();
    let (peak, lobe) = (r.peak_lag(), r.main_lobe_width());
    Some((lo / c + peak - lobe, hi / c + peak + lobe))
}
