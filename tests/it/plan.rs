//! The sweep planner on the simulated Boehler bench as it ships
//! (`config/scenes/lifimax-25cm.toml`, 640 x 240), run as a user would: `pptof plan` writes
//! a sweep file, and what it promises is measured, by the daemon running the plan
//! (20 mm worst case) and by `pptof simulate` / `pptof depth` (20 mm p99).

use pptof::daemon::config::Config;
use pptof::daemon::notify::Notifier;
use pptof::daemon::{Handle, Options};
use pptof_client::Client;
use serde_json::Value;
use std::path::Path;
use std::time::Duration;

use crate::common::run;

const SCENE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/config/scenes/lifimax-25cm.toml"
);

/// `pptof ARGS`, which must succeed with one JSON line.
fn pptof(args: &[&str]) -> Value {
    let o = run::pptof(args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("one JSON line")
}

fn plan(quantile: &str, out: &Path, extra: &[&str]) -> Value {
    let mut args = vec![
        "plan",
        "--scene",
        SCENE,
        "--range-m",
        "0.24,0.28",
        "--target-mm",
        "20",
        "--quantile",
        quantile,
        "--out",
        out.to_str().unwrap(),
        // The bench is a dark box: its surfaces, as its depth runs state them.
        "--surfaces-m",
        "0.1,1.0",
    ];
    args.extend_from_slice(extra);
    pptof(&args)
}

/// |z error| of every valid pixel against the world's truth, sorted (m).
fn errors(world: &hw_sim::world::World, depth: &[f32], validity: &[u8]) -> Vec<f64> {
    let p = &world.pixels;
    let mut e: Vec<f64> = (0..validity.len())
        .filter(|&i| validity[i] == 0)
        .map(|i| {
            assert!(
                p.hit[i] && p.signal_e[i] > 0.0,
                "pixel {i} valid without light"
            );
            (depth[i] as f64 - p.truth_depth_m[i]).abs()
        })
        .collect();
    e.sort_by(f64::total_cmp);
    e
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// The worst-case plan (met by 90 % of frames): at most 120 raw frames (a uniform set over
/// the same window needs more), loaded by the daemon as written; the daemon running it uses exactly its raw
/// frames (none discarded), reports bench seconds within 5 % of raw frames / 5 fps, and its
/// frames' valid pixels have p99 |z error| <= 20 mm and worst <= 25 mm.
#[test]
fn a_worst_case_plan_holds_on_the_daemon_in_fewer_raw_frames() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("planned.toml");
    let p = plan("max", &file, &[]);
    let raw = p["raw_frames"].as_u64().unwrap();
    let k = p["frames_per_delay"].as_u64().unwrap();
    let m = p["delays_ns"].as_array().unwrap().len() as u64;
    assert_eq!(raw, m * k);
    assert!(raw <= 120, "{p}");
    assert_eq!(p["confidence"].as_f64(), Some(0.9), "{p}");
    assert!(p["predicted_max_m"].as_f64().unwrap() <= 0.020, "{p}");
    let uniform = p["uniform_raw_frames_for_target"].as_u64().unwrap();
    assert!(uniform > raw, "{p}");
    let cfg = format!(
        "[daemon]\nsocket = \"{}\"\nsocket_group = \"\"\n[camera]\nbackend = \"sim\"\n\
         [scene]\nfile = \"{SCENE}\"\n[sweeps]\nfile = \"planned.toml\"\nstart = \"planned\"\n\
         [depth]\nsurfaces_m = [0.1, 1.0]\n",
        dir.path().join("pptof.sock").display()
    );
    std::fs::write(dir.path().join("pptofd.toml"), cfg).unwrap();
    let d = Handle::spawn(Options {
        config: Config::load(&dir.path().join("pptofd.toml")).unwrap(),
        socket: None,
        notifier: Notifier::none(),
        signals: false,
    })
    .unwrap();
    let world =
        hw_sim::world::World::new(hw_sim::scene::SceneConfig::load(Path::new(SCENE)).unwrap())
            .unwrap();
    let mut c = Client::connect(&d.socket).unwrap();
    c.subscribe(&["depth", "validity"]).unwrap();
    let mut all = Vec::new();
    let mut ended_us = 0;
    for _ in 0..2 {
        let f = c.next_frame(Duration::from_secs(60)).unwrap();
        assert_eq!(f.header.sweep, "planned");
        // The exposure window on the board's clock: its length the bench time, and each
        // frame's light collected after the last one's.
        let [start, end] = f.header.exposure_board_us;
        assert!(
            start >= ended_us && end > start,
            "{start}..{end} after {ended_us}"
        );
        assert!(((end - start) as f64 * 1e-6 - f.header.bench_seconds).abs() < 1e-9);
        ended_us = end;
        assert_eq!(
            (f.header.raw_frames_used, f.header.raw_frames_discarded),
            (raw, 0)
        );
        let want = raw as f64 / 5.0;
        assert!(
            (f.header.bench_seconds - want).abs() <= 0.05 * want,
            "{} bench s for {raw} frames",
            f.header.bench_seconds
        );
        let depth = f.f32s("depth").unwrap().unwrap();
        let v = f.validity().unwrap().unwrap();
        all.extend(errors(&world, &depth, &v));
    }
    all.sort_by(f64::total_cmp);
    let lit = world.pixels.signal_e.iter().filter(|&&e| e > 0.0).count();
    assert!(
        all.len() as f64 >= 0.99 * 2.0 * lit as f64,
        "{} of {lit}",
        all.len() / 2
    );
    let (p99, worst) = (quantile(&all, 0.99), *all.last().unwrap());
    println!(
        "planned {raw} raw frames: p99 {:.1} mm, worst {:.1} mm",
        p99 * 1e3,
        worst * 1e3
    );
    assert!(p99 <= 0.020, "p99 {p99}");
    assert!(worst <= 0.025, "worst {worst}");
    let s = c.status().unwrap();
    assert_eq!(s.counters.raw_frames_discarded_late, 0);
    assert_eq!(s.counters.raw_frames_discarded_settle, 0);
    d.shutdown().unwrap();
}

/// The p99 plan: at most 40 raw frames, and the measured p99 of a simulated sweep of it
/// (its delays, its frames averaged) is at most 20 mm.
#[test]
fn a_p99_plan_holds_in_at_most_forty_raw_frames() {
    let dir = tempfile::tempdir().unwrap();
    // `pptof simulate` renders at the scene's own exposure: the plan keeps it.
    let p = plan(
        "p99",
        &dir.path().join("planned.toml"),
        &["--keep-exposure"],
    );
    let raw = p["raw_frames"].as_u64().unwrap();
    assert!(raw <= 40, "{p}");
    let delays: Vec<String> = p["delays_ns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.to_string())
        .collect();
    let k = p["frames_per_delay"].to_string();
    let sim = dir.path().join("sim");
    pptof(&[
        "simulate",
        "--scene",
        SCENE,
        "--delays-ns",
        &delays.join(","),
        "--frames-per-delay",
        &k,
        "--out",
        sim.to_str().unwrap(),
    ]);
    let d = pptof(&[
        "depth",
        "--in",
        sim.to_str().unwrap(),
        "--geometry",
        SCENE,
        "--surfaces-m",
        "0.1,1.0",
        "--frames-per-delay",
        &k,
        "--truth",
        "--out",
        dir.path().join("depth").to_str().unwrap(),
    ]);
    let t = &d["truth"];
    println!("planned {raw} raw frames: {t}");
    assert_eq!(t["unlit_valid"].as_u64(), Some(0));
    assert!(t["lit_valid_fraction"].as_f64().unwrap() >= 0.99, "{t}");
    let p99 = t["p99_abs_error_m"].as_f64().unwrap();
    assert!(p99 <= 0.020, "{t}");
    // Measured against predicted: within 15 %.
    let predicted = p["predicted_p99_m"].as_f64().unwrap();
    assert!((p99 / predicted - 1.0).abs() < 0.15, "{p99} vs {predicted}");
}

/// Plans in bench seconds at the simulated libroyale's 45 fps: the exposure is raised to
/// the saturation limit (the frame period, 22.2 ms, is not the limit), which takes fewer
/// raw frames and so fewer bench seconds than the plan at 5 ms; the planned sweep's
/// brightest tap over the range, rendered by the world at that exposure, stays 5 sigma below
/// full scale; with --keep-exposure the plan is the one at 5 ms.
#[test]
fn a_plan_in_bench_seconds_raises_the_exposure_within_saturation() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("planned.toml");
    let p = plan("max", &file, &["--frame-rate-hz", "45"]);
    println!("45 fps: {p}");
    let at = &p["at_exposure"];
    let exposure = p["exposure_us"].as_u64().unwrap();
    assert_eq!(at["exposure_us"].as_u64(), Some(5000), "{p}");
    assert!(exposure > 5000, "{p}");
    let (secs, secs_at) = (
        p["bench_seconds"].as_f64().unwrap(),
        at["bench_seconds"].as_f64().unwrap(),
    );
    assert!(secs < secs_at, "{p}");
    let raw = p["raw_frames"].as_f64().unwrap();
    assert!((secs - raw / 45.0).abs() < 1e-3, "{p}");
    assert!(p["predicted_max_m"].as_f64().unwrap() <= 0.020, "{p}");
    assert!(std::fs::read_to_string(&file)
        .unwrap()
        .contains(&format!("exposure_us = {exposure}\n")));
    // The brightest tap of the planned delays at the planned exposure.
    let world =
        hw_sim::world::World::new(hw_sim::scene::SceneConfig::load(Path::new(SCENE)).unwrap())
            .unwrap();
    let delays: Vec<f64> = p["delays_ns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() * 1e-9)
        .collect();
    let sweep = world.sweep(&delays, hw_sim::world::Noise::None, 0);
    let (px, n) = (&world.pixels, world.pixels.width * world.pixels.height);
    let scale = exposure as f64 / (world.sensor.exposure_s * 1e6);
    let mut brightest: f64 = 0.0;
    for i in (0..n).filter(|&i| px.hit[i] && (0.24..=0.28).contains(&px.truth_depth_m[i])) {
        for j in 0..delays.len() {
            let (d, s) = (sweep.diff[j * n + i] as f64, sweep.sum[j * n + i] as f64);
            brightest = brightest.max(0.5 * (s + d.abs()) * scale);
        }
    }
    let s = &world.sensor;
    let sigma =
        (brightest / s.electrons_per_dn + (s.read_noise_e / s.electrons_per_dn).powi(2)).sqrt();
    let room = s.full_scale_dn - s.black_level_dn;
    println!("brightest planned tap at {exposure} us: {brightest:.0} DN above black, room {room}");
    assert!(
        brightest + 5.0 * sigma <= room,
        "{brightest} + 5 x {sigma} > {room}"
    );
    // Kept at 5 ms, the plan is the one at 5 ms.
    let kept = plan("max", &file, &["--frame-rate-hz", "45", "--keep-exposure"]);
    assert_eq!(kept["exposure_us"].as_u64(), Some(5000));
    assert_eq!(kept["raw_frames"], at["raw_frames"]);
}
