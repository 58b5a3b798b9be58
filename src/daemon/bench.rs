//! Opening the bench for each camera backend: the serial instruments (the delayer and the
//! threshold generator, or the operator's note for a manual one) and the camera (the
//! simulated board, the vendor USB board, or the UVC firmware through V4L2), into the
//! acquisition the daemon's thread will run.

use super::config::{Backend, Config, SettleFrames, ThresholdMode};
use super::wiring::{serve, Bench};
use super::{DaemonError, Options, Ready};
use crate::acquisition::{Acquisition, AcquisitionParams, Settle};
use crate::device::pmd::camera::Camera;
use crate::device::pmd::driver::{open_with_backoff, BoardError, PmdBoard};
use crate::device::prologix::Prologix;
use crate::device::psd::Psd;
use crate::device::pulsegen::{PulseSettings, Slope, ThresholdGenerator};
use hw_sim::bench::SimBench;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The threshold generator's settings from the config.
fn pulse_settings(cfg: &Config) -> PulseSettings {
    let t = &cfg.threshold;
    PulseSettings {
        high_v: t.high_v,
        low_v: t.low_v,
        width_s: t.width_ns * 1e-9,
        slope: if t.slope == "negative" {
            Slope::Negative
        } else {
            Slope::Positive
        },
    }
}

/// Open the delayer and apply the threshold settings (serial instruments, any backend).
fn open_serial(
    cfg: &Config,
    psd_path: &Path,
    gpib_path: &Path,
) -> Result<(Psd, PulseSettings, String), DaemonError> {
    let psd = Psd::open(psd_path, cfg.delayer.baud)
        .map_err(|e| DaemonError::Delayer(format!("{}: {e}", psd_path.display())))?;
    let settings = pulse_settings(cfg);
    let mut gen = match cfg.threshold.mode {
        ThresholdMode::Manual => ThresholdGenerator::Manual,
        ThresholdMode::Hp8112a => ThresholdGenerator::Hp8112a {
            gpib: Prologix::open(gpib_path, cfg.threshold.baud)
                .map_err(|e| DaemonError::Threshold(format!("{}: {e}", gpib_path.display())))?,
            addr: cfg.threshold.address,
        },
    };
    let note = gen
        .apply(&settings)
        .map_err(|e| DaemonError::Threshold(e.to_string()))?;
    tracing::info!("threshold generator: {note}");
    if cfg.threshold.mode == ThresholdMode::Manual {
        tracing::warn!(
            "manual threshold generator: set V_th = {} V on the front panel; {note}",
            cfg.threshold.threshold_v
        );
    }
    let desc = format!(
        "{}: {} slope, high {:.2} V, low {:.2} V, width {:.1} ns, V_th {:.2} V",
        match cfg.threshold.mode {
            ThresholdMode::Manual => "manual (front panel)".to_string(),
            ThresholdMode::Hp8112a => format!("HP 8112A at GPIB {}", cfg.threshold.address),
        },
        format!("{:?}", settings.slope).to_lowercase(),
        settings.high_v,
        settings.low_v,
        settings.width_s * 1e9,
        cfg.threshold.threshold_v
    );
    Ok((psd, settings, desc))
}

fn acquisition<C: Camera>(
    cfg: &Config,
    psd: Psd,
    board: C,
    settings: PulseSettings,
) -> Acquisition<C> {
    let mut acq = Acquisition::new(
        psd,
        board,
        AcquisitionParams {
            frames_per_delay: 1,
            settle: match cfg.camera.settle_frames {
                SettleFrames::Auto => Settle::Auto {
                    margin: Duration::from_millis(cfg.camera.settle_margin_ms),
                },
                SettleFrames::Count(n) => Settle::Frames(n),
            },
            frame_timeout: Duration::from_millis(cfg.camera.frame_timeout_ms),
            tap_full_scale: cfg.sensor.tap_full_scale(),
        },
    );
    acq.threshold = Some(settings);
    acq.keep_trace = false;
    acq
}

pub(super) fn run_until(
    opts: Options,
    stop: tokio::sync::watch::Receiver<bool>,
    ready: std::sync::mpsc::Sender<Ready>,
) -> Result<(), DaemonError> {
    let cfg = &opts.config;
    super::listen::check_free(opts.socket.as_ref().unwrap_or(&cfg.daemon.socket))?;
    match cfg.camera.backend {
        Backend::Sim => {
            let (bench, dir) = start_sim_bench(cfg)?;
            bench
                .board
                .lock()
                .expect("simulated board")
                .set_realtime(cfg.sim.realtime);
            let (psd, settings, note) = open_serial(cfg, &bench.psd_path(), &bench.gpib_path())?;
            let link = bench.board.clone();
            let board = PmdBoard::open(crate::device::pmd::sim::SimLink(link.clone()))
                .map_err(|e| DaemonError::Board(e.to_string()))?;
            let world = bench.world.clone();
            let bench = Arc::new(Mutex::new(bench));
            let b = Bench {
                acq: acquisition(cfg, psd, board, settings),
                connect: Box::new(move || {
                    PmdBoard::open(crate::device::pmd::sim::SimLink(link.clone()))
                }),
                threshold_note: note,
                lens: None,
            };
            let r = serve(opts, b, Some(world), Some(bench), stop, ready);
            let _ = std::fs::remove_dir_all(&dir);
            r
        }
        Backend::Usb => {
            let (psd, settings, note) = open_serial(cfg, &cfg.delayer.port, &cfg.threshold.port)?;
            let ids = [(cfg.camera.vid, cfg.camera.pid, "configured board")];
            let ctx = crate::device::pmd::usb::context()
                .map_err(|e| DaemonError::Board(e.to_string()))?;
            let link = move || crate::device::pmd::usb::RusbLink::open(&ctx, &ids);
            let board = open_with_backoff(link.clone(), Duration::from_secs(2))
                .map_err(|e| DaemonError::Board(e.to_string()))?;
            let b = Bench {
                acq: acquisition(cfg, psd, board, settings),
                connect: Box::new(move || {
                    link().map_err(BoardError::from).and_then(PmdBoard::open)
                }),
                threshold_note: note,
                lens: None,
            };
            serve(opts, b, None, None, stop, ready)
        }
        Backend::V4l2 => v4l2_bench(opts, stop, ready),
        Backend::Royale => royale_bench(opts, stop, ready),
    }
}

/// The simulated bench of `[scene] file` and its folder (the instruments' pseudo-terminals).
fn start_sim_bench(cfg: &Config) -> Result<(SimBench, std::path::PathBuf), DaemonError> {
    let world = super::prepare::sim_world(cfg)?;
    remove_stale_sim_dirs(&std::env::temp_dir());
    let dir = std::env::temp_dir().join(format!(
        "{SIM_DIR_PREFIX}{}-{}",
        std::process::id(),
        SIM_RUNS.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir)?;
    let bench =
        SimBench::start(world, &dir, cfg.sim.seed).map_err(|e| DaemonError::Sim(e.to_string()))?;
    Ok((bench, dir))
}

/// The delay line of the simulated bench the simulated libroyale renders at.
static SIM_DELAY: Mutex<Option<Arc<hw_sim::instruments::psd::DelayLine>>> = Mutex::new(None);

/// The simulated libroyale's view of the delayer: the delay (ps) held at `at_us`
/// (microseconds since the Unix epoch, Royale's timestamps).
extern "C" fn sim_delay_at(at_us: i64) -> u32 {
    let line = SIM_DELAY.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let Some(line) = line else { return 0 };
    let now_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as i64);
    let age = Duration::from_micros(now_us.saturating_sub(at_us).max(0) as u64);
    match std::time::Instant::now().checked_sub(age) {
        Some(t) => line.at(t),
        None => line.get(),
    }
}

/// Attach the simulated libroyale at `library` to the world of `scene` and the delay line
/// in [`SIM_DELAY`] (its own symbol, which pmd's library does not have).
fn attach_sim_royale(library: &Path, scene: &Path, seed: u64) -> Result<(), DaemonError> {
    type Attach =
        unsafe extern "C" fn(*const std::ffi::c_char, u64, extern "C" fn(i64) -> u32, u32) -> u32;
    let fail = |detail: String| {
        DaemonError::Board(format!(
            "{}: [royale] simulate = true: {detail}",
            library.display()
        ))
    };
    // SAFETY: the simulated libroyale's initialisers have no requirements; the library
    // stays loaded (the backend loads it again), so the symbol stays valid.
    let lib = unsafe { libloading::Library::new(library) }.map_err(|e| fail(e.to_string()))?;
    let attach: libloading::Symbol<'_, Attach> = unsafe { lib.get(b"pptof_sim_royale_attach") }
        .map_err(|_| fail("not the simulated libroyale (no pptof_sim_royale_attach)".into()))?;
    let scene = std::ffi::CString::new(scene.to_string_lossy().into_owned())
        .map_err(|_| fail("the scene path holds a NUL byte".into()))?;
    // SAFETY: the symbol has this C type in hw-sim/royale; the path outlives the call.
    let status = unsafe { attach(scene.as_ptr(), seed, sim_delay_at, 1) };
    if status != 0 {
        return Err(fail(format!(
            "attaching the scene failed (status {status})"
        )));
    }
    std::mem::forget(lib);
    Ok(())
}

/// pmd's SDK: the camera through `libroyale.so`, the same serial instruments; with
/// `[royale] simulate`, the simulated libroyale over the simulated bench.
fn royale_bench(
    opts: Options,
    stop: tokio::sync::watch::Receiver<bool>,
    ready: std::sync::mpsc::Sender<Ready>,
) -> Result<(), DaemonError> {
    use crate::device::royale::RoyaleCamera;
    let cfg = &opts.config;
    let settings = cfg
        .royale
        .settings()
        .map_err(|e| DaemonError::Board(format!("[royale] activation_code_file: {e}")))?;
    let open = {
        let settings = settings.clone();
        move || RoyaleCamera::open(settings.clone())
    };
    let reopen = open.clone();
    let connect: Box<dyn FnMut() -> Result<RoyaleCamera, BoardError> + Send> =
        Box::new(move || reopen().map_err(|e| BoardError::Capture(e.to_string())));
    if cfg.royale.simulate {
        let (bench, dir) = start_sim_bench(cfg)?;
        let (psd, pulse, note) = open_serial(cfg, &bench.psd_path(), &bench.gpib_path())?;
        *SIM_DELAY.lock().unwrap_or_else(|e| e.into_inner()) = Some(bench.psd.delay_cell());
        let scene = cfg
            .scene
            .file
            .as_ref()
            .expect("checked: simulate needs a scene");
        attach_sim_royale(&settings.library, scene, cfg.sim.seed)?;
        let mut camera = open().map_err(|e| DaemonError::Board(e.to_string()))?;
        check_royale_camera(cfg, &mut camera)?;
        tracing::info!("Royale camera {} ({})", camera.id, settings.use_case);
        let world = bench.world.clone();
        let b = Bench {
            lens: camera.lens(),
            acq: acquisition(cfg, psd, camera, pulse),
            connect,
            threshold_note: note,
        };
        let r = serve(
            opts,
            b,
            Some(world),
            Some(Arc::new(Mutex::new(bench))),
            stop,
            ready,
        );
        let _ = std::fs::remove_dir_all(&dir);
        return r;
    }
    let (psd, pulse, note) = open_serial(cfg, &cfg.delayer.port, &cfg.threshold.port)?;
    let mut camera = open().map_err(|e| DaemonError::Board(e.to_string()))?;
    check_royale_camera(cfg, &mut camera)?;
    tracing::info!("Royale camera {} ({})", camera.id, settings.use_case);
    let b = Bench {
        lens: camera.lens(),
        acq: acquisition(cfg, psd, camera, pulse),
        connect,
        threshold_note: note,
    };
    serve(opts, b, None, None, stop, ready)
}

/// What only the camera can tell, asked before anything runs: the config's exposure and
/// frame rate within the camera's limits (Royale refuses what its use case cannot do), and
/// `[royale] a_frame` / `b_frame` among the use case's raw frames (which Royale says only
/// in a frame: one is captured). Each refusal names the config's line; a setting that can
/// never work does not start a daemon that faults forever.
fn check_royale_camera(
    cfg: &Config,
    camera: &mut crate::device::royale::RoyaleCamera,
) -> Result<(), DaemonError> {
    let text = std::fs::read_to_string(&cfg.origin).unwrap_or_default();
    let refuse = |table: &str, key: &str, value: String, allowed: String| {
        DaemonError::Config(super::config::ConfigError::Invalid(Box::new(
            super::config::Located {
                path: cfg.origin.clone(),
                line: pptof_base::toml_lines::locate(&text, table, 0, key),
                table: table.into(),
                key: key.into(),
                value,
                allowed,
            },
        )))
    };
    let c = &cfg.camera;
    let fps = c.frame_rate_hz.min(1e6 / c.exposure_us.max(1) as f64);
    if let Err(e) = camera.configure(c.exposure_us, fps) {
        let e = e.to_string();
        return Err(if e.contains("xposure") {
            refuse(
                "camera",
                "exposure_us",
                c.exposure_us.to_string(),
                format!("what the camera takes ({e})"),
            )
        } else {
            refuse(
                "camera",
                "frame_rate_hz",
                c.frame_rate_hz.to_string(),
                format!(
                    "a rate the camera's use case `{}` runs at ({e})",
                    cfg.royale.use_case
                ),
            )
        });
    }
    let wait = Duration::from_millis(c.frame_timeout_ms).max(Duration::from_secs(2));
    let k = camera.raw_frames_per_frame(wait).map_err(|e| {
        DaemonError::Board(format!(
            "a first frame, to learn the use case's raw frames: {e}"
        ))
    })?;
    let (a, b) = (cfg.royale.a_frame, cfg.royale.b_frame);
    if a.max(b) >= k {
        let key = if a >= k { "a_frame" } else { "b_frame" };
        return Err(refuse(
            "royale",
            key,
            format!("{} (a_frame {a}, b_frame {b})", a.max(b)),
            format!(
                "a raw frame of the use case `{}`, which has {k}: 0 to {}",
                cfg.royale.use_case,
                k.saturating_sub(1)
            ),
        ));
    }
    Ok(())
}

/// The UVC firmware variant: frames through V4L2, the same serial instruments.
#[cfg(feature = "v4l2")]
fn v4l2_bench(
    opts: Options,
    stop: tokio::sync::watch::Receiver<bool>,
    ready: std::sync::mpsc::Sender<Ready>,
) -> Result<(), DaemonError> {
    use crate::device::pmd::v4l2::V4l2Board;
    let cfg = &opts.config;
    let (psd, settings, note) = open_serial(cfg, &cfg.delayer.port, &cfg.threshold.port)?;
    let device = cfg.camera.device.clone();
    let board = V4l2Board::open(&device).map_err(|e| DaemonError::Board(e.to_string()))?;
    let b = Bench {
        acq: acquisition(cfg, psd, board, settings),
        connect: Box::new(move || {
            V4l2Board::open(&device).map_err(|e| BoardError::Capture(e.to_string()))
        }),
        threshold_note: note,
        lens: None,
    };
    serve(opts, b, None, None, stop, ready)
}

#[cfg(not(feature = "v4l2"))]
fn v4l2_bench(
    opts: Options,
    _stop: tokio::sync::watch::Receiver<bool>,
    _ready: std::sync::mpsc::Sender<Ready>,
) -> Result<(), DaemonError> {
    Err(DaemonError::Unsupported(format!(
        "{}: [camera] backend = \"v4l2\": this pptofd was built without V4L2 support; \
         rebuild with `cargo build --release --features v4l2` (needs Debian's libclang-dev)",
        opts.config.origin.display()
    )))
}

static SIM_RUNS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);

/// The simulated bench's folders (its pseudo-terminals' names): `pptofd-sim-PID-N` in the
/// temporary folder, removed when the daemon ends.
const SIM_DIR_PREFIX: &str = "pptofd-sim-";

/// Remove the simulated-bench folders of daemons that are gone (a kill -9 or a crash
/// leaves them behind); a folder of a process that still runs is left alone.
fn remove_stale_sim_dirs(tmp: &std::path::Path) {
    let Ok(entries) = std::fs::read_dir(tmp) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix(SIM_DIR_PREFIX))
            .and_then(|rest| rest.split('-').next())
            .and_then(|p| p.parse::<i32>().ok())
        else {
            continue;
        };
        // SAFETY: signal 0 sends nothing; it only asks whether the process exists.
        let gone = pid > 0
            && unsafe { libc::kill(pid, 0) } == -1
            && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH);
        if gone && std::fs::remove_dir_all(e.path()).is_ok() {
            tracing::info!(
                "removed {} (left by a daemon that is gone)",
                e.path().display()
            );
        }
    }
}
