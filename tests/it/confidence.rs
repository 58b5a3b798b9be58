//! The confidence map's promise on the simulated Boehler bench as it ships
//! (`config/scenes/lifimax-25cm.toml`, seed 1, one 640x240 frame): a pixel marked valid has
//! light, a lit pixel is marked valid, and valid pixels' path errors follow the CRLB they
//! report. Run as a user would: `pptof simulate`, then `pptof depth --truth`.

use serde_json::Value;
use std::path::{Path, PathBuf};

use crate::common::run;
use run::pptof;

const SCENE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/config/scenes/lifimax-25cm.toml"
);

/// Simulate the bench at `delays_ns` into a fresh folder under `root`.
fn simulate(root: &Path, name: &str, delays_ns: &str) -> PathBuf {
    simulate_scene(root, name, Path::new(SCENE), delays_ns, 1)
}

/// Simulate `scene` at `delays_ns` with noise `seed` into a fresh folder under `root`.
fn simulate_scene(root: &Path, name: &str, scene: &Path, delays_ns: &str, seed: u64) -> PathBuf {
    simulate_with(root, name, scene, delays_ns, seed, &[])
}

/// [`simulate_scene`] with more options (`--frames-per-delay K`).
fn simulate_with(
    root: &Path,
    name: &str,
    scene: &Path,
    delays_ns: &str,
    seed: u64,
    extra: &[&str],
) -> PathBuf {
    let dir = root.join(name);
    let seed = seed.to_string();
    let mut args = vec![
        "simulate",
        "--scene",
        scene.to_str().unwrap(),
        "--delays-ns",
        delays_ns,
        "--seed",
        &seed,
        "--out",
        dir.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = pptof(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    dir
}

/// `pptof depth` on `input` with `args`, expected to refuse them: its message.
fn refused(input: &Path, args: &[&str], out: &Path) -> String {
    let mut all = vec!["depth", "--in", input.to_str().unwrap()];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--out", out.to_str().unwrap()]);
    let o = pptof(&all);
    assert_eq!(o.status.code(), Some(2));
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// `pptof depth --truth` with `extra` options: its JSON line. The bench is a dark box
/// (nothing beyond the backdrop at 40 cm), which `--surfaces-m 0.1,1.0` states unless
/// `extra` says otherwise: its 9 ns windows cannot tell a target from a side lobe of a
/// farther wall, so without it every pixel would be ambiguous.
fn depth(dir: &Path, extra: &[&str]) -> Value {
    let mut args = Vec::from(extra);
    if !extra
        .iter()
        .any(|a| a.starts_with("--surfaces-m") || a.starts_with("--ambiguity"))
    {
        args.extend_from_slice(&["--surfaces-m", "0.1,1.0"]);
    }
    depth_in(dir, Path::new(SCENE), &args)
}

fn f(v: &Value, key: &str) -> f64 {
    v["truth"][key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} in {v}"))
}

#[test]
fn sixteen_delays_keep_every_promise() {
    let tmp = tempfile::tempdir().unwrap();
    let delays: Vec<String> = (0..16)
        .map(|i| format!("{:.1}", 17.5 + 0.6 * i as f64))
        .collect();
    let dir = simulate(tmp.path(), "m16", &delays.join(","));
    let v = depth(&dir, &[]);
    assert_eq!(v["noise"], "model", "{v}");
    assert!(f(&v, "unlit_valid") <= 2.0, "{v}");
    assert!(f(&v, "lit_valid_fraction") >= 0.999, "{v}");
    let w3 = f(&v, "path_within_3crlb");
    assert!((0.995..=0.999).contains(&w3), "{v}");
    assert!(f(&v, "path_within_4crlb") >= 0.9997, "{v}");
    assert_eq!(f(&v, "path_beyond_5crlb"), 0.0, "{v}");
    assert!(f(&v, "worst_abs_error_m") <= 0.070, "{v}");
    // The unlit pixels are the light test's: every one of them.
    let unlit = v["validity"]["no light"].as_f64().unwrap();
    assert!(unlit > 30_000.0, "{v}");

    // Without A + B the residual decides, with M - 3 degrees of freedom: still no unlit
    // pixel passes, at the price of some lit ones.
    let r = depth(&dir, &["--noise", "residual"]);
    assert_eq!(r["noise"], "residual");
    assert!(f(&r, "unlit_valid") <= 2.0, "{r}");
    assert!(f(&r, "lit_valid_fraction") >= 0.99, "{r}");
}

#[test]
fn four_delays_keep_their_bound_with_either_offset() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = simulate(tmp.path(), "m4", "19,21,23,25");
    let free = depth(&dir, &[]);
    assert!(f(&free, "unlit_valid") <= 2.0, "{free}");
    assert!(f(&free, "path_within_3crlb") >= 0.995, "{free}");
    assert!(f(&free, "worst_abs_error_m") <= 0.430, "{free}");
    let zero = depth(&dir, &["--offset", "zero"]);
    assert!(f(&zero, "unlit_valid") <= 2.0, "{zero}");
    assert!(f(&zero, "lit_valid_fraction") >= 0.999, "{zero}");
    assert!(f(&zero, "path_within_3crlb") >= 0.995, "{zero}");
    assert!(f(&zero, "worst_abs_error_m") <= 0.160, "{zero}");
    // With a free offset four delays leave n = 3 dimensions for the correlation, and at
    // 1e-6 it cannot tell every faint modulation from none: the lit pixels it rejects are
    // "no signal", never marked valid with a wrong bound. Measured 49.6 %.
    let lit = f(&free, "lit_valid_fraction");
    assert!((0.3..0.999).contains(&lit), "{free}");
    // A room without other light may accept ambient-only pixels more often.
    let loose = depth(&dir, &["--modulation-false-alarm", "0.1"]);
    assert!(f(&loose, "lit_valid_fraction") >= 0.999, "{loose}");
    assert!(f(&loose, "unlit_valid") <= 2.0, "{loose}");
    assert!(f(&loose, "path_within_3crlb") >= 0.995, "{loose}");
}

/// `pptof calibrate noise` on a dark sweep (the lamp at 1e-15 W) and a flat one (the bench
/// itself, with its spread of brightness) gives back the simulated sensor's 1 e-/DN and
/// 5 e-, and `pptof depth` takes the file it writes.
#[test]
fn the_noise_model_is_measured_by_photon_transfer() {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(SCENE).unwrap();
    let dark_text = text.replace("transmit_power_w = 0.015 ", "transmit_power_w = 1e-15 ");
    assert_ne!(text, dark_text, "the scene's lamp power line moved");
    let dark_scene = tmp.path().join("dark.toml");
    std::fs::write(&dark_scene, dark_text).unwrap();
    let delays = "17.5,18.7,19.9,21.1,22.3,23.5,24.7,25.9";
    let flat = simulate(tmp.path(), "flat", delays);
    let dark = simulate_scene(tmp.path(), "dark", &dark_scene, delays, 3);
    let model = tmp.path().join("noise.toml");
    let o = pptof(&[
        "calibrate",
        "noise",
        "--dark",
        dark.to_str().unwrap(),
        "--flat",
        flat.to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    let gain = v["electrons_per_dn"].as_f64().unwrap();
    let read = v["read_noise_e"].as_f64().unwrap();
    assert!((gain - 1.0).abs() < 0.03, "{v}");
    assert!((read / 5.0 - 1.0).abs() < 0.03, "{v}");
    assert!(v["dark_offset_dn"].as_f64().unwrap().abs() < 0.5, "{v}");
    let d = depth(&flat, &["--noise-file", model.to_str().unwrap()]);
    assert_eq!(d["noise"], "model");
    assert!(
        f(&d, "unlit_valid") <= 2.0 && f(&d, "lit_valid_fraction") >= 0.999,
        "{d}"
    );

    // An impossible model is refused with its file, line and range.
    let bad = tmp.path().join("bad.toml");
    std::fs::write(
        &bad,
        "electrons_per_dn = 1.0\nread_noise_e = nan\ndark_offset_dn = 0.0\n",
    )
    .unwrap();
    let x = tmp.path().join("x");
    let err = refused(&flat, &["--noise-file", bad.to_str().unwrap()], &x);
    assert!(
        err.contains("bad.toml:2: read_noise_e = NaN: allowed: 0 to 1e6 e-"),
        "{err}"
    );
    let err = refused(&flat, &["--gain-e-per-dn", "0"], &x);
    assert!(err.contains("--gain-e-per-dn 0: allowed: above 0"), "{err}");
}

/// With `[camera] subpixels = 4` every pixel integrates 16 sub-rays, so those across the
/// star's edges mix paths: valid pixels still keep to their bound, and the unmixed lit
/// ones stay valid.
#[test]
fn mixed_pixels_do_not_break_the_bound() {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(SCENE).unwrap();
    let sub = text.replace("[camera]\n", "[camera]\nsubpixels = 4\n");
    let scene = tmp.path().join("sub4.toml");
    std::fs::write(&scene, sub).unwrap();
    let delays: Vec<String> = (0..16)
        .map(|i| format!("{:.1}", 17.5 + 0.6 * i as f64))
        .collect();
    let dir = simulate_scene(tmp.path(), "s16", &scene, &delays.join(","), 1);
    assert!(dir.join("truth_mixed.npy").exists());
    let v = depth(&dir, &[]);
    assert!(
        f(&v, "mixed_valid") > 100.0,
        "the render has mixed pixels: {v}"
    );
    assert!(f(&v, "beyond_5crlb_fraction_of_valid") <= 5e-4, "{v}");
    assert!(f(&v, "unmixed_lit_valid_fraction") >= 0.95, "{v}");
    assert!(f(&v, "unlit_valid") <= 2.0, "{v}");
}

/// `pptof depth --truth` on the sweep in `dir`, placed with `scene`, with `extra`: the JSON line.
fn depth_in(dir: &Path, scene: &Path, extra: &[&str]) -> Value {
    let out = dir.join("out");
    let mut args = vec![
        "depth",
        "--in",
        dir.to_str().unwrap(),
        "--geometry",
        scene.to_str().unwrap(),
        "--truth",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = pptof(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("one JSON line")
}

/// Valid pixels whose true path puts the correlation peak beyond the swept delays (the
/// reference peaks at zero lag), with how far beyond the farthest is (ns) and the largest
/// error of theirs in bounds.
fn valid_beyond_window(dir: &Path) -> (usize, f64, f64) {
    let read = |f: &str| pptof::io::npy::read(&dir.join(f)).unwrap().data;
    let (delays, truth) = (read("delays.npy"), read("truth_path.npy"));
    let (validity, path, crlb) = (
        read("out/validity.npy"),
        read("out/path.npy"),
        read("out/crlb.npy"),
    );
    let (lo, hi) = (delays[0], delays[delays.len() - 1]);
    let c = 299_792_458.0;
    let (mut n, mut far, mut bounds) = (0, 0.0f64, 0.0f64);
    for i in 0..truth.len() {
        let tau = truth[i] / c;
        if validity[i] == 0.0 && (tau < lo || tau > hi) {
            n += 1;
            far = far.max((tau - hi).max(lo - tau) * 1e9);
            bounds = bounds.max((path[i] - truth[i]).abs() / crlb[i]);
        }
    }
    (n, far, bounds)
}

/// In a room (`config/scenes/room-1m.toml`: a back wall 3 m behind the target, a floor
/// and a side wall) a 9 ns window cannot tell the target from the back wall's side lobe,
/// and with no surfaces stated every pixel says so (code 10) instead of coming back valid
/// 5.9 m off (14,304 such pixels before the test). Sixteen delays over 45 ns, more than
/// the lobe spacing, tell the lobes apart: measured 125,503 valid (81.7 %), 99.71 % within
/// 3 bounds, one pixel at 5.27 bounds, none unlit, none whose peak lies beyond the window;
/// with the room stated (`--surfaces-m 0.3,6`) 150,163 valid (97.8 %).
#[test]
fn a_room_s_far_wall_is_never_taken_for_the_target() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/room-1m.toml");
    let list = |first: f64, step: f64| -> String {
        (0..16)
            .map(|i| format!("{:.2}", first + step * i as f64))
            .collect::<Vec<_>>()
            .join(",")
    };
    let narrow = simulate_scene(tmp.path(), "narrow", &scene, &list(15.5, 0.6), 1);
    let v = depth_in(&narrow, &scene, &[]);
    assert_eq!(v["validity"]["valid"], 0, "{v}");
    assert!(v["validity"]["ambiguous"].as_u64() > Some(20_000), "{v}");
    // Without the test the back wall's side lobe is valid, metres off (in z: 3.97 m).
    let off = depth_in(&narrow, &scene, &["--ambiguity", "off"]);
    assert!(f(&off, "path_beyond_5crlb") > 0.3, "{off}");
    assert!(f(&off, "worst_abs_error_m") > 3.0, "{off}");

    let wide = simulate_scene(tmp.path(), "wide", &scene, &list(0.0, 3.0), 1);
    let v = depth_in(&wide, &scene, &[]);
    assert_eq!(f(&v, "unlit_valid"), 0.0, "{v}");
    assert!(v["validity"]["valid"].as_u64() > Some(120_000), "{v}");
    assert!(f(&v, "path_within_3crlb") >= 0.995, "{v}");
    assert!(f(&v, "path_beyond_5crlb") <= 1e-5, "{v}");
    assert!(f(&v, "worst_abs_error_m") < 0.3, "{v}");
    let (n, far, bounds) = valid_beyond_window(&wide);
    assert_eq!(
        n, 0,
        "{n} valid beyond the window, up to {far} ns, {bounds} bounds"
    );
    let stated = depth_in(&wide, &scene, &["--surfaces-m", "0.3,6"]);
    assert!(
        stated["validity"]["valid"].as_u64() > Some(145_000),
        "{stated}"
    );
    assert!(f(&stated, "path_within_3crlb") >= 0.995, "{stated}");
    assert!(f(&stated, "path_beyond_5crlb") <= 1e-5, "{stated}");
}

/// The 2 m room's back wall lies past the 45 ns of the delays: the pixels whose peak falls
/// at most a sixth of a lobe past the last delay are valid and hold their bound (the
/// window's edge), none farther. Measured with the room stated: 121,480 valid, 960 of them
/// up to 0.79 ns past the edge, at most 3.99 bounds off; 99.69 % within 3 bounds.
#[test]
fn surfaces_just_past_the_window_hold_their_bound_and_farther_ones_are_not_valid() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/room-2m.toml");
    let delays: Vec<String> = (0..16).map(|i| format!("{:.2}", 3.0 * i as f64)).collect();
    let dir = simulate_scene(tmp.path(), "wide", &scene, &delays.join(","), 1);
    let v = depth_in(&dir, &scene, &["--surfaces-m", "0.3,6"]);
    assert_eq!(f(&v, "unlit_valid"), 0.0, "{v}");
    assert!(f(&v, "path_within_3crlb") >= 0.995, "{v}");
    assert_eq!(f(&v, "path_beyond_5crlb"), 0.0, "{v}");
    let (n, far, bounds) = valid_beyond_window(&dir);
    assert!(
        n > 0 && far < 1.2 && bounds < 5.0,
        "{n} valid beyond, {far} ns, {bounds} bounds"
    );
}

/// A second return 0.3 m of path behind the first at 0.3 of its strength
/// (`room-multipath.toml`) biases every pixel by 69 mm of path, unseen by any shape test
/// at these SNRs: 86.97 % of valid pixels within 3 bounds at 16 delays over 45 ns. The
/// multipath bound (`--multipath bound`) covers the bias on every pixel (measured 99.99 %
/// within 3 bounds, none beyond 5) without moving an estimate, at a price: the bounds are
/// 8.4 times wider (medians), and only 148 of 130,275 pixels show the spread beyond its
/// noise (resolved). On a room without multipath the bound resolves pixels at its rate
/// (122 of 125,489 at 1e-3).
#[test]
fn the_multipath_bound_covers_a_second_return_at_its_price() {
    let tmp = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let delays: Vec<String> = (0..16).map(|i| format!("{:.2}", 3.0 * i as f64)).collect();
    let median = |v: &[f32]| {
        let mut x: Vec<f32> = v.iter().copied().filter(|c| c.is_finite()).collect();
        x.sort_by(f32::total_cmp);
        x[x.len() / 2]
    };
    let read = |dir: &Path, f: &str| pptof::io::npy::read(&dir.join(f)).unwrap().data;
    for (name, multipath) in [("room-multipath", true), ("room-1m", false)] {
        let scene = root.join(format!("config/scenes/{name}.toml"));
        let dir = simulate_scene(tmp.path(), name, &scene, &delays.join(","), 1);
        let plain = depth_in(&dir, &scene, &[]);
        let plain_crlb: Vec<f32> = read(&dir, "out/crlb.npy")
            .iter()
            .map(|&c| c as f32)
            .collect();
        let plain_path = read(&dir, "out/path.npy");
        let v = depth_in(&dir, &scene, &["--multipath", "bound"]);
        let bound: Vec<f32> = read(&dir, "out/crlb.npy")
            .iter()
            .map(|&c| c as f32)
            .collect();
        let path = read(&dir, "out/path.npy");
        let valid = v["validity"]["valid"].as_u64().unwrap();
        assert_eq!(valid, plain["validity"]["valid"].as_u64().unwrap(), "{v}");
        assert!(valid > 100_000, "{v}");
        // No estimate moves.
        let same = path
            .iter()
            .zip(&plain_path)
            .all(|(a, b)| a == b || (a.is_nan() && b.is_nan()));
        assert!(same, "the bound moved an estimate");
        assert!(f(&v, "path_within_3crlb") >= 0.995, "{v}");
        assert_eq!(f(&v, "path_beyond_5crlb"), 0.0, "{v}");
        let ratio = median(&bound) / median(&plain_crlb);
        let resolved = v["multipath"]["resolved"].as_u64().unwrap();
        // The bound counts the pixels it met; the steady-light test marks a few after.
        let met = resolved + v["multipath"]["bounded"].as_u64().unwrap();
        let mixed = v["validity"]["mixed"].as_u64().unwrap();
        assert!(met >= valid && met <= valid + mixed, "{v}");
        println!(
            "{name}: within 3 {} -> {}, bound x{ratio:.2}, resolved {resolved} of {valid}",
            f(&plain, "path_within_3crlb"),
            f(&v, "path_within_3crlb")
        );
        assert!(ratio > 1.0 && ratio < 20.0, "{ratio}");
        if multipath {
            assert!(f(&plain, "path_within_3crlb") < 0.95, "{plain}");
        } else {
            // Resolved where no second return exists: at most twice the rate.
            assert!(resolved as f64 <= 2e-3 * valid as f64, "{v}");
        }
    }
}

/// The planner's own sets in a room (`pptof plan --target-mm 20`, the 90 % worst case, at
/// the scene's exposure, no surfaces stated): the 1 m room's free choice (7 delays x 38
/// measured) and the 2 m room's best four delays (4 x 121). Each plan predicts that the
/// distant-hypothesis test keeps at least 0.95 of its pixels; simulated so and estimated
/// with the plan's frames, it does (measured 55,579 valid for 55,582 planned pixels, and
/// 60,341 for the 2 m room's 38,082), no unlit pixel is valid, at least 99.5 % of valid pixels lie within
/// 3 bounds and none beyond 5, no valid pixel's surface lies beyond the window (but for a
/// sixth of a lobe at its edge, within its bound), and the errors are the planned ones
/// (p99 within 15 % of the prediction, the worst within 1.5 times the target).
#[test]
fn the_planners_sets_keep_every_promise_in_a_room() {
    let tmp = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let four = ["--min-delays", "4", "--max-delays", "4"];
    for (name, range, extra) in [
        ("room-1m", "0.9,1.1", &[][..]),
        ("room-2m", "1.8,2.2", &four[..]),
    ] {
        let scene = root.join(format!("config/scenes/{name}.toml"));
        let mut args = vec![
            "plan",
            "--scene",
            scene.to_str().unwrap(),
            "--range-m",
            range,
            "--target-mm",
            "20",
            "--keep-exposure",
        ];
        args.extend_from_slice(extra);
        let o = pptof(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let plan: Value = serde_json::from_slice(&o.stdout).unwrap();
        assert!(
            plan["predicted_kept_share"].as_f64() >= Some(0.95),
            "{plan}"
        );
        let delays: Vec<String> = plan["delays_ns"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.to_string())
            .collect();
        let k = plan["frames_per_delay"].to_string();
        let dir = simulate_with(
            tmp.path(),
            name,
            &scene,
            &delays.join(","),
            1,
            &["--frames-per-delay", &k],
        );
        let v = depth_in(&dir, &scene, &["--frames-per-delay", &k]);
        let pixels = plan["pixels"].as_f64().unwrap();
        let valid = v["validity"]["valid"].as_f64().unwrap();
        assert!(valid >= 0.95 * pixels, "{name}: {v}");
        assert_eq!(f(&v, "unlit_valid"), 0.0, "{name}: {v}");
        assert!(f(&v, "path_within_3crlb") >= 0.995, "{name}: {v}");
        assert_eq!(f(&v, "path_beyond_5crlb"), 0.0, "{name}: {v}");
        let (n, far, bounds) = valid_beyond_window(&dir);
        assert!(
            n == 0 || (far < 1.2 && bounds < 5.0),
            "{name}: {n} valid beyond, {far} ns, {bounds} bounds"
        );
        let p99 = plan["predicted_p99_m"].as_f64().unwrap();
        assert!(
            (f(&v, "p99_abs_error_m") / p99 - 1.0).abs() < 0.15,
            "{name}: {v} against {plan}"
        );
        assert!(f(&v, "worst_abs_error_m") < 0.03, "{name}: {v}");
    }
}
