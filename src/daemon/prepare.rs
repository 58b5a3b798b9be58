//! Everything a start checks before it opens a device, in one place, so that
//! `pptofd --check-config` refuses exactly what a start would: the scene file (parsed and
//! validated, with its file and line) and, on the simulated bench, its world and the board's
//! frame limits; the stage's setup (reference, noise, mask, geometry); the depth range of
//! interest; the sweeps file against the memory budget; the start sweep against the range;
//! the socket's group.

use super::config::{self, Backend, Config};
use super::setup::{locate_start, stage_setup, window_of_interest};
use super::{groups, sweeps, DaemonError};
use crate::stage::Stage;
use pptof_protocol::setup::Setup;
use std::collections::BTreeMap;
use std::sync::Arc;

/// What a start has ready before its threads run.
pub(super) struct Prepared {
    pub setup: Setup,
    /// None: uncalibrated (`[calibration] reference` not written yet).
    pub stage: Option<Arc<Stage>>,
    /// Sample delays of interest (s), from `[depth] range_m`.
    pub window: Option<(f64, f64)>,
    /// The sweeps of `[sweeps] file` by name.
    pub library: BTreeMap<String, sweeps::Sweep>,
    /// The sweep to start with.
    pub first: Option<sweeps::Sweep>,
}

/// Build the stage and read the sweeps for a bench whose delayer reaches `max_ps`; `world`
/// is the simulated bench's, `lens` the camera's own where it reports one.
pub(super) fn prepare(
    cfg: &Config,
    world: Option<&hw_sim::world::World>,
    lens: Option<&pptof_base::lens::Lens>,
    max_ps: u32,
) -> Result<Prepared, DaemonError> {
    check_group(cfg)?;
    let t = std::time::Instant::now();
    let setup = stage_setup(cfg, world, lens)?;
    let t_setup = t.elapsed();
    let stage = match &cfg.calibration.reference {
        Some(p) if !p.exists() => {
            tracing::warn!(
                "{}; depth is refused until then, raw sweeps and recording run",
                super::calibration::uncalibrated_note(p)
            );
            None
        }
        _ => Some(Arc::new(Stage::new(setup.clone())?)),
    };
    tracing::info!(
        "depth stage: reference of {} rows (d_o {:.4} m) in {:.0} ms, stage in {:.0} ms; noise: {}",
        setup.reference.len(),
        setup.depth_offset_m,
        t_setup.as_secs_f64() * 1e3,
        (t.elapsed() - t_setup).as_secs_f64() * 1e3,
        match &setup.noise {
            Some(n) => format!(
                "model ({} e-/DN, {} e- read, dark {} DN)",
                n.electrons_per_dn, n.read_noise_e, n.dark_offset_dn
            ),
            None => "each pixel's residual".into(),
        }
    );
    let window = stage.as_ref().and_then(|s| window_of_interest(cfg, s));
    if stage.is_none() && cfg.depth.range_m.is_some() {
        tracing::warn!(
            "[depth] range_m: not applied while uncalibrated (the delays that see it follow              from the reference); it applies from the next start once calibrated"
        );
    }
    let (library, first) = read_sweeps(cfg, max_ps)?;
    let planned_later = |s: &sweeps::Sweep| {
        s.target.is_some().then(|| {
            format!(
                "sweep `{}` is a target sweep, planned from a depth frame when started: start \
                 another sweep here and `pptof sweep start {}` once it runs",
                s.name, s.name
            )
        })
    };
    if let Some(e) = first
        .as_ref()
        .and_then(|s| planned_later(s).or_else(|| s.check_window(window).err()))
    {
        return Err(start_refused(cfg, e));
    }
    if let Some((lo, hi)) = window {
        tracing::info!(
            "depth range {:?} m: sweeping only delays in {:.3}..{:.3} ns",
            cfg.depth.range_m.unwrap_or_default(),
            lo * 1e9,
            hi * 1e9
        );
    }
    Ok(Prepared {
        setup,
        stage,
        window,
        library,
        first,
    })
}

/// `[daemon] socket_group` names a group of this machine (or is empty).
fn check_group(cfg: &Config) -> Result<(), DaemonError> {
    let group = &cfg.daemon.socket_group;
    if !group.is_empty() && groups::group_id(group).is_none() {
        return Err(DaemonError::Config(config::ConfigError::Invalid(Box::new(
            config::Located {
                path: cfg.origin.clone(),
                line: std::fs::read_to_string(&cfg.origin)
                    .map(|t| pptof_base::toml_lines::locate(&t, "daemon", 0, "socket_group"))
                    .unwrap_or(0),
                table: "daemon".into(),
                key: "socket_group".into(),
                value: format!("{group:?}"),
                allowed: format!(
                    "a group of this machine (create it: groupadd --system {group}), or \"\" for the daemon's own"
                ),
            },
        ))));
    }
    Ok(())
}

/// `[sweeps] start` refused, with its line and why.
fn start_refused(cfg: &Config, allowed: String) -> DaemonError {
    DaemonError::Config(config::ConfigError::Invalid(Box::new(config::Located {
        path: cfg.origin.clone(),
        line: locate_start(cfg),
        table: "sweeps".into(),
        key: "start".into(),
        value: format!("{:?}", cfg.sweeps.start),
        allowed,
    })))
}

/// The sweeps of `[sweeps] file` by name (checked against a delayer of `max_ps` and the
/// memory budget), and the sweep to start with (`[sweeps] start`; None when it is empty),
/// naming the config's line if it is unknown.
fn read_sweeps(
    cfg: &Config,
    max_ps: u32,
) -> Result<(BTreeMap<String, sweeps::Sweep>, Option<sweeps::Sweep>), DaemonError> {
    let mut lib = BTreeMap::new();
    if let Some(f) = &cfg.sweeps.file {
        for s in sweeps::load_within(f, max_ps, &budget(cfg))? {
            lib.insert(s.name.clone(), s);
        }
    }
    if cfg.sweeps.start.is_empty() {
        return Ok((lib, None));
    }
    match lib.get(&cfg.sweeps.start).cloned() {
        Some(first) => Ok((lib, Some(first))),
        None => Err(start_refused(
            cfg,
            format!(
                "a sweep of {}: {}",
                cfg.sweeps
                    .file
                    .as_ref()
                    .map_or(String::new(), |f| f.display().to_string()),
                lib.keys().cloned().collect::<Vec<_>>().join(", ")
            ),
        )),
    }
}

/// The memory budget of sweeps: `[daemon] memory_budget_mb` over the frame's pixels (the
/// scene's camera, else the board's 640 x 240) and the raw sweeps that can wait at once.
pub(crate) fn budget(cfg: &Config) -> sweeps::Budget {
    let pixels = cfg
        .scene
        .file
        .as_ref()
        .and_then(|p| hw_sim::scene::SceneConfig::load(p).ok())
        .map_or(640 * 240, |s| s.camera.width * s.camera.height);
    sweeps::Budget {
        pixels,
        in_flight: cfg.depth.queue + cfg.depth.workers + 1,
        raw_ring: cfg.daemon.client_queue,
        bytes: cfg.daemon.memory_budget_mb << 20,
    }
}

/// The simulated bench's world from `[scene] file` (the sim backend, and Royale's
/// `simulate`), refused where the simulated board could not send its frames.
pub(super) fn sim_world(cfg: &Config) -> Result<hw_sim::world::World, DaemonError> {
    let Some(path) = cfg.scene.file.as_ref() else {
        return Err(DaemonError::Scene(format!(
            "{}: a simulated bench needs [scene] file",
            cfg.origin.display()
        )));
    };
    let scene =
        hw_sim::scene::SceneConfig::load(path).map_err(|e| DaemonError::Scene(e.to_string()))?;
    let text = std::fs::read_to_string(path).unwrap_or_default();
    // Both simulated cameras (the board's wire format and the simulated libroyale) carry
    // 12-bit taps: a deeper scene ADC would be clipped without a word.
    if scene.sensor.adc_bits > 12 {
        return Err(DaemonError::Scene(format!(
            "{}:{}: [sensor] adc_bits = {}: the simulated cameras' taps are 12-bit; allowed \
             on the simulated bench: 1 to 12 (a real camera's depth is the config's [sensor] \
             adc_bits)",
            path.display(),
            pptof_base::toml_lines::locate(&text, "sensor", 0, "adc_bits"),
            scene.sensor.adc_bits
        )));
    }
    if cfg.camera.backend == Backend::Sim {
        let max = crate::device::pmd::protocol::MAX_SIDE;
        for (key, v) in [
            ("width", scene.camera.width),
            ("height", scene.camera.height),
        ] {
            if v > max {
                return Err(DaemonError::Scene(format!(
                    "{}:{}: [camera] {key} = {v}: the PMD board's frames are at most {max} \
                     pixels a side (docs/pmd-usb-protocol.md); allowed with [camera] backend = \
                     \"sim\": 1 to {max}",
                    path.display(),
                    pptof_base::toml_lines::locate(&text, "camera", 0, key)
                )));
            }
        }
    }
    hw_sim::world::World::new(scene).map_err(|e| DaemonError::Scene(e.to_string()))
}

/// What `pptofd --check-config` checks, as a start would short of opening a device: the
/// scene (and the simulated bench's world), the stage's setup, the depth range, the sweeps
/// file within the memory budget and its start sweep (against the delayer's nominal
/// 0-50 ns, as no delayer is asked), and the socket's group.
pub fn check(cfg: &Config) -> Result<(), DaemonError> {
    let simulated = cfg.camera.backend == Backend::Sim
        || (cfg.camera.backend == Backend::Royale && cfg.royale.simulate);
    let world = simulated.then(|| sim_world(cfg)).transpose()?;
    prepare(
        cfg,
        world.as_ref(),
        None,
        crate::device::delay::DEFAULT_MAX_PS,
    )?;
    Ok(())
}
