//! The small simulated bench the daemon and acquisition tests run (80 x 30 pixels of the
//! LiFiMAX Boehler scene, with the same field of view) and an in-process daemon on it.
//! Shared by the integration tests' modules and by `tests/royale.rs` (a crate of its own:
//! it counts allocations), which uses part of it.
#![allow(dead_code)]

use pptof::daemon::config::Config;
use pptof::daemon::notify::Notifier;
use pptof::daemon::{Handle, Options};
use std::path::{Path, PathBuf};

pub const LIFIMAX: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/config/scenes/lifimax-25cm.toml"
);

pub const SWEEPS: &str = r#"
[[sweep]]
name = "small-16"
scheme = "uniform"
count = 16
start_ns = 17.5
width_ns = 9.0

[[sweep]]
name = "wide"
scheme = "uniform"
count = 49
start_ns = 0.0
width_ns = 48.0

[[sweep]]
name = "small-8"
scheme = "uniform"
count = 8
start_ns = 18.0
width_ns = 8.0
"#;

/// The LiFiMAX scene text `scene` at 80 x 30 pixels with the same field of view (the pitch
/// scaled with the size) and the lamp dimmed to suit the larger pixels.
pub fn small_scene(scene: &str) -> String {
    scene
        .replace("width = 640", "width = 80")
        .replace("height = 240", "height = 30")
        .replace(
            "pixel_pitch_m = [10e-6, 10e-6]",
            "pixel_pitch_m = [80e-6, 80e-6]",
        )
        .replace("transmit_power_w = 0.015", "transmit_power_w = 2.5e-4")
}

/// The small bench's correlation curve, as the daemon computes it from the simulated world
/// (`[calibration] reference` absent): computed once per test process and written beside
/// each bench as the lab's calibrated reference would be, since computing it takes 2.5 s
/// of every daemon start here. The curve depends on the lamp and the reference chain only,
/// which no test changes. `config/sim.toml` and the process tests of the shipped configs
/// still take the world's own curve.
pub fn write_reference(scene: &str, path: &Path) {
    static ROWS: std::sync::OnceLock<Vec<f64>> = std::sync::OnceLock::new();
    let rows = ROWS.get_or_init(|| {
        let cfg = hw_sim::scene::SceneConfig::parse(scene, Path::new("scene.toml")).unwrap();
        let w = hw_sim::world::World::new(cfg).unwrap();
        let grid = pptof::depth::reference::default_lag_grid(w.source.default_window());
        pptof::depth::reference::correlation_rows(
            &w.correlation.table(grid.0, grid.1, grid.2).values,
            grid,
        )
    });
    pptof::io::npy::write_f64(path, &[rows.len() / 2, 2], rows).unwrap();
}

/// A small LiFiMAX bench (80 x 30 pixels, the same field of view) and its config.
///
/// The bench is the paper's dark box (the star, a backdrop, nothing beyond 1 m), and the
/// config says so (`[depth] surfaces_m = [0.1, 1.0]`, added to `extra`'s `[depth]` or as
/// one), as `config/sim.toml` does: its 9 ns sweeps cannot tell a target from a side lobe
/// of a farther wall, so without it every pixel would be ambiguous.
pub fn bench_files(dir: &Path, extra: &str) -> PathBuf {
    let extra = if extra.contains("surfaces_m") {
        extra.to_string()
    } else if extra.contains("[depth]\n") {
        extra.replacen("[depth]\n", "[depth]\nsurfaces_m = [0.1, 1.0]\n", 1)
    } else {
        format!("{extra}\n[depth]\nsurfaces_m = [0.1, 1.0]\n")
    };
    let scene = small_scene(&std::fs::read_to_string(LIFIMAX).unwrap());
    write_reference(&scene, &dir.join("reference.npy"));
    std::fs::write(dir.join("scene.toml"), scene).unwrap();
    std::fs::write(dir.join("sweeps.toml"), SWEEPS).unwrap();
    let cfg = format!(
        r#"
[daemon]
socket = "{}"
socket_group = ""
client_queue = 2

[camera]
backend = "sim"
frame_timeout_ms = 1000
reopen_s = 5.0

[scene]
file = "scene.toml"

[sweeps]
file = "sweeps.toml"
start = "small-16"

[calibration]
reference = "reference.npy"
{extra}
"#,
        dir.join("pptof.sock").display()
    );
    let path = dir.join("pptofd.toml");
    std::fs::write(&path, cfg).unwrap();
    path
}

pub fn spawn(dir: &Path, extra: &str) -> Handle {
    spawn_file(&bench_files(dir, extra))
}

/// The daemon of the config file at `path`, in process, without signals or notifications.
pub fn spawn_file(path: &Path) -> Handle {
    try_spawn_file(path).unwrap()
}

/// [`spawn_file`], or why the daemon would not start.
pub fn try_spawn_file(path: &Path) -> Result<Handle, pptof::daemon::DaemonError> {
    Handle::spawn(Options {
        config: Config::load(path).unwrap(),
        socket: None,
        notifier: Notifier::none(),
        signals: false,
    })
}

pub fn truth(dir: &Path) -> hw_sim::world::World {
    let cfg = hw_sim::scene::SceneConfig::load(&dir.join("scene.toml")).unwrap();
    hw_sim::world::World::new(cfg).unwrap()
}

/// The simulated libroyale the workspace built (royale-sim is a dev-dependency, so it is
/// built with the tests): the newest `libroyale*.so` beside this test's executable.
pub fn royale_library() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let deps = exe.parent().unwrap();
    let mut found: Vec<PathBuf> = [deps, deps.parent().unwrap()]
        .iter()
        .flat_map(|d| std::fs::read_dir(d).into_iter().flatten().flatten())
        .map(|e| e.path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n.starts_with("libroyale") && n.ends_with(".so")
        })
        .collect();
    found.sort_by_key(|p| std::fs::metadata(p).and_then(|m| m.modified()).ok());
    found
        .pop()
        .expect("the simulated libroyale.so, built with the tests (royale-sim)")
}

/// The small bench's files with the camera through the simulated libroyale
/// (`[royale] simulate`), at 45 frames per second.
pub fn royale_bench_files(dir: &Path) -> PathBuf {
    let extra = format!(
        r#"
[royale]
library = "{}"
activation_code = "SIM-LEVEL2"
use_case = "PPTOF_EXTREF_5FPS"
simulate = true
"#,
        royale_library().display()
    );
    let path = bench_files(dir, &extra);
    let text = std::fs::read_to_string(&path).unwrap().replace(
        "backend = \"sim\"",
        "backend = \"royale\"\nframe_rate_hz = 45.0",
    );
    std::fs::write(&path, text).unwrap();
    path
}
