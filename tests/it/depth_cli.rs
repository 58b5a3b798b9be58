//! `pptof depth` as scripts use it: the simulate -> depth round trip, outputs, and errors.

use pptof::io::npy;
use std::path::Path;
use std::process::{Command, Output};

use crate::common::run;
use run::pptof;

/// `pptof depth` on the sweep in `input`, placing points with the scene `geometry`, a dark
/// box with nothing beyond 1 m (`--surfaces-m`), as the test benches are.
fn depth_placed(input: &Path, geometry: &str, out: &Path) -> Output {
    pptof(&[
        "depth",
        "--in",
        input.to_str().unwrap(),
        "--geometry",
        geometry,
        "--surfaces-m",
        "0.1,1.0",
        "--out",
        out.to_str().unwrap(),
    ])
}

/// `pptof simulate` of `scene` at `delays` (ns, comma-separated) into `out`; it must succeed.
fn simulate(scene: &str, delays: &str, out: &Path) {
    let o = pptof(&[
        "simulate",
        "--scene",
        scene,
        "--delays-ns",
        delays,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// `m` delays `step` ns apart from `first` ns, comma-separated as `--delays-ns` takes them.
fn delay_list(first: f64, step: f64, m: usize) -> String {
    (0..m)
        .map(|i| format!("{:.2}", first + i as f64 * step))
        .collect::<Vec<_>>()
        .join(",")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// A LiFiMAX bench scene at 80x30 pixels, written to `dir`.
fn scene(dir: &Path) -> String {
    let text = r#"
[source]
kind = "lifimax"
symbols = 256

[emitter]
position_m = [0.05, 0.473, 0.563]
aim_m = [0.07, 0.215, 0.85]
transmit_power_w = 2e-4

[reference]
position_m = [0.07, 0.235, 0.60]
gain_v_per_a = 5e5

[camera]
position_m = [0.07, 0.215, 0.60]
look_at_m = [0.07, 0.215, 0.85]
width = 80
height = 30
pixel_pitch_m = [80e-6, 80e-6]

[scene]
depth_offset_m = 4.5

[[object]]
kind = "boehler"
center_m = [0.07, 0.215, 0.85]
normal = [0.0, 0.0, -1.0]
radius_m = 0.05
hub_radius_m = 0.004
spokes = 8
step_m = 0.02

[[object]]
kind = "plane"
point_m = [0.0, 0.0, 1.0]
normal = [0.0, 0.0, -1.0]
reflectivity = 0.5
"#;
    let p = dir.join("lifimax.toml");
    std::fs::write(&p, text).unwrap();
    p.to_string_lossy().into_owned()
}

#[test]
fn simulate_then_depth_recovers_the_scene_within_its_bounds() {
    let dir = tempfile::tempdir().unwrap();
    let s = scene(dir.path());
    let sim = dir.path().join("sim");
    simulate(&s, &delay_list(12.0, 0.6, 16), &sim);
    let out = dir.path().join("depth");
    let o = depth_placed(&sim, &s, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    let line = String::from_utf8(o.stdout).unwrap();
    assert!(
        line.contains("\"pixels\": 2400") && line.contains("\"valid_fraction\""),
        "{line}"
    );
    let path = npy::read(&out.join("path.npy")).unwrap();
    let crlb = npy::read(&out.join("crlb.npy")).unwrap();
    let validity = npy::read(&out.join("validity.npy")).unwrap();
    let depth = npy::read(&out.join("depth.npy")).unwrap();
    let truth_path = npy::read(&sim.join("truth_path.npy")).unwrap();
    let truth_depth = npy::read(&sim.join("truth_depth.npy")).unwrap();
    assert_eq!(validity.dtype, npy::Dtype::U8);
    // float32 like `grab`'s frames, with the intrinsics beside them.
    for a in [&path, &crlb, &depth] {
        assert_eq!(a.dtype, npy::Dtype::F32);
    }
    let yaml = std::fs::read_to_string(out.join("camera_info.yaml")).unwrap();
    assert!(
        yaml.contains("image_width: 80\nimage_height: 30\n"),
        "{yaml}"
    );
    assert_eq!(path.shape, vec![30, 80]);
    let (mut valid, mut within, mut se_z) = (0, 0, 0.0);
    for i in 0..2400 {
        if validity.data[i] == 0.0 {
            valid += 1;
            let err = (path.data[i] - truth_path.data[i]).abs();
            if err <= 3.0 * crlb.data[i] {
                within += 1;
            }
            se_z += (depth.data[i] - truth_depth.data[i]).powi(2);
        } else {
            assert!(path.data[i].is_nan() && depth.data[i].is_nan());
        }
    }
    let rmse_z = (se_z / valid as f64).sqrt();
    let mut crlbs: Vec<f64> = crlb
        .data
        .iter()
        .copied()
        .filter(|c| c.is_finite())
        .collect();
    crlbs.sort_by(f64::total_cmp);
    println!("{line}valid {valid}/2400, within 3 CRLB {within}, depth RMSE {rmse_z:.4} m, median CRLB {:.4} m", crlbs[crlbs.len() / 2]);
    // The back disc in the spokes' shadow and the dim wall carry no usable signal at this
    // light level: about a quarter of the pixels are flagged, the rest valid.
    assert!(valid > 1500, "{valid}");
    // 3 sigma covers 99.7 % of Gaussian errors; allow a little for the threshold region.
    assert!(within as f64 >= 0.98 * valid as f64, "{within} of {valid}");
    // z moves about half as much as the path: the depth error sits below the path bound.
    assert!(rmse_z < crlbs[crlbs.len() / 2], "{rmse_z}");
    // The image and the cloud are there and readable.
    let png = std::fs::read(out.join("depth.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let ply = std::fs::read(out.join("cloud.ply")).unwrap();
    assert!(String::from_utf8_lossy(&ply).contains(&format!("element vertex {valid}\n")));
    // Every estimator runs on the same input.
    for e in ["paper", "gaussian", "sines", "fourier"] {
        let o = pptof(&[
            "depth",
            "--in",
            sim.to_str().unwrap(),
            "--estimator",
            e,
            "--out",
            dir.path().join(e).to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{e}: {}", stderr(&o));
    }
    let o = pptof(&[
        "depth",
        "--in",
        sim.to_str().unwrap(),
        "--offset",
        "zero",
        "--out",
        dir.path().join("z").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // The simulator writes float32; the same sweep as float64 takes the double-precision
    // kernel, the float32 one the kernel reading single-precision planes: the same frame.
    let sweep = npy::read(&sim.join("sweep.npy")).unwrap();
    assert_eq!(sweep.dtype, npy::Dtype::F32);
    let sim64 = dir.path().join("sim64");
    std::fs::create_dir(&sim64).unwrap();
    for f in std::fs::read_dir(&sim).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, sim64.join(f.file_name().unwrap())).unwrap();
    }
    npy::write_f64(&sim64.join("sweep.npy"), &sweep.shape, &sweep.data).unwrap();
    let out64 = dir.path().join("depth64");
    let o = depth_placed(&sim64, &s, &out64);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in [
        "path.npy",
        "amplitude.npy",
        "crlb.npy",
        "validity.npy",
        "depth.npy",
    ] {
        let (a, b) = (
            npy::read(&out.join(f)).unwrap(),
            npy::read(&out64.join(f)).unwrap(),
        );
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert!(bits(&a.data) == bits(&b.data), "{f} differs");
    }
}

#[test]
fn malformed_input_is_exit_2_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ok_sweep = vec![1.0f32; 4 * 2 * 3];
    let write_good = || {
        npy::write_f32(&d.join("sweep.npy"), &[4, 2, 3], &ok_sweep).unwrap();
        npy::write_f64(&d.join("delays.npy"), &[4], &[0.0, 1e-9, 2e-9, 3e-9]).unwrap();
        let rows: Vec<f64> = (0..100)
            .flat_map(|i| {
                [
                    (i as f64 - 50.0) * 1e-9,
                    (-((i as f64 - 50.0) / 10.0).powi(2)).exp(),
                ]
            })
            .collect();
        npy::write_f64(&d.join("reference.npy"), &[100, 2], &rows).unwrap();
    };
    let out = d.join("out");
    let run = || {
        pptof(&[
            "depth",
            "--in",
            d.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
    };
    write_good();
    let o = run();
    assert!(o.status.success(), "{}", stderr(&o));
    type Case<'a> = (&'a str, Box<dyn Fn() + 'a>, &'a str);
    let cases: Vec<Case> = vec![
        (
            "2-D sweep",
            Box::new(|| npy::write_f32(&d.join("sweep.npy"), &[4, 6], &ok_sweep).unwrap()),
            "expected M x H x W",
        ),
        (
            "uint8 sweep",
            Box::new(|| npy::write_u8(&d.join("sweep.npy"), &[4, 2, 3], &[1; 24]).unwrap()),
            "expected float32 or float64",
        ),
        (
            "delays count",
            Box::new(|| npy::write_f64(&d.join("delays.npy"), &[3], &[0.0, 1e-9, 2e-9]).unwrap()),
            "has 3 delays but sweep.npy has 4",
        ),
        (
            "empty delays",
            Box::new(|| npy::write_f64(&d.join("delays.npy"), &[0], &[]).unwrap()),
            "the delay set is empty",
        ),
        (
            "negative delay",
            Box::new(|| {
                npy::write_f64(&d.join("delays.npy"), &[4], &[-1e-9, 1e-9, 2e-9, 3e-9]).unwrap()
            }),
            "delay 0: delay -1e-9 s is negative",
        ),
        (
            "repeated delay",
            Box::new(|| {
                npy::write_f64(&d.join("delays.npy"), &[4], &[0.0, 1e-9, 1e-9, 3e-9]).unwrap()
            }),
            "delays 1 and 2 are both 1 ns",
        ),
        (
            "off-grid delay",
            Box::new(|| {
                npy::write_f64(&d.join("delays.npy"), &[4], &[0.0, 1.005e-9, 2e-9, 3e-9]).unwrap()
            }),
            "not on the delayer's 10 ps grid",
        ),
        (
            "delay past the delayer's range",
            Box::new(|| {
                npy::write_f64(&d.join("delays.npy"), &[4], &[0.0, 1e-9, 2e-9, 60e-9]).unwrap()
            }),
            "above the delayer's maximum",
        ),
        (
            "float32 delays",
            Box::new(|| npy::write_f32(&d.join("delays.npy"), &[4], &[0.0; 4]).unwrap()),
            "expected float64",
        ),
        (
            "NaN reference",
            Box::new(|| {
                npy::write_f64(
                    &d.join("reference.npy"),
                    &[4, 2],
                    &[0.0, 1.0, 1e-9, f64::NAN, 2e-9, 0.5, 3e-9, 0.2],
                )
                .unwrap()
            }),
            "not finite",
        ),
        (
            "non-monotonic lags",
            Box::new(|| {
                npy::write_f64(
                    &d.join("reference.npy"),
                    &[4, 2],
                    &[0.0, 1.0, 2e-9, 0.8, 1e-9, 0.5, 3e-9, 0.2],
                )
                .unwrap()
            }),
            "strictly increasing",
        ),
        (
            "reference shape",
            Box::new(|| npy::write_f64(&d.join("reference.npy"), &[8], &[0.0; 8]).unwrap()),
            "expected float64 of shape (N, 2)",
        ),
        (
            "not an npy",
            Box::new(|| std::fs::write(d.join("sweep.npy"), b"garbage").unwrap()),
            "not an NPY file",
        ),
        (
            "missing file",
            Box::new(|| std::fs::remove_file(d.join("delays.npy")).unwrap()),
            "cannot read",
        ),
    ];
    for (what, break_it, message) in cases {
        write_good();
        break_it();
        let o = run();
        assert_eq!(o.status.code(), Some(2), "{what}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains(message), "{what}: {e}");
        assert!(
            e.contains(d.to_str().unwrap()) || what == "delays count",
            "{what} names the file: {e}"
        );
    }
}

#[test]
fn calibrate_over_a_plane_then_depth_with_the_calibrated_reference() {
    let dir = tempfile::tempdir().unwrap();
    // The LiFiMAX bench looking at a plane 25 cm away, no ambient light.
    let plane = scene(dir.path()).replace(".toml", "-plane.toml");
    let text = std::fs::read_to_string(scene(dir.path())).unwrap();
    let cut = text.find("[[object]]").unwrap();
    let plane_text = format!(
        "{}[[object]]\nkind = \"plane\"\npoint_m = [0.0, 0.0, 0.85]\nnormal = [0.0, 0.0, -1.0]\nreflectivity = 0.8\n",
        &text[..cut]
    );
    std::fs::write(&plane, plane_text).unwrap();
    let sim = dir.path().join("plane-sweep");
    simulate(&plane, &delay_list(0.0, 0.25, 201), &sim);
    let cal = dir.path().join("cal");
    let o = pptof(&[
        "calibrate",
        "--in",
        sim.to_str().unwrap(),
        "--plane",
        &plane,
        "--out",
        cal.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let line = String::from_utf8(o.stdout).unwrap();
    let d_o: f64 = line
        .split("\"depth_offset_m\": ")
        .nth(1)
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    // The scene's d_o is 4.5 m; the model's curve peaks within a few ps of zero lag.
    assert!((d_o - 4.5).abs() < 0.01, "{line}");
    // Depth of the Boehler scene with the calibrated curve (d_o enters through the scene).
    let star = dir.path().join("star");
    let s = scene(dir.path());
    simulate(&s, &delay_list(12.0, 0.6, 16), &star);
    std::fs::copy(cal.join("reference.npy"), star.join("reference.npy")).unwrap();
    let out = dir.path().join("star-depth");
    let o = pptof(&[
        "depth",
        "--in",
        star.to_str().unwrap(),
        "--geometry",
        &s,
        "--surfaces-m",
        "0.1,1.0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let depth = npy::read(&out.join("depth.npy")).unwrap();
    let truth = npy::read(&star.join("truth_depth.npy")).unwrap();
    let errs: Vec<f64> = depth
        .data
        .iter()
        .zip(&truth.data)
        .filter(|(d, _)| d.is_finite())
        .map(|(d, t)| (d - t).abs())
        .collect();
    let mut sorted = errs.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    println!(
        "calibrated: d_o {d_o:.4} m, {} valid pixels, median depth error {:.1} mm",
        errs.len(),
        median * 1e3
    );
    assert!(
        errs.len() > 1500 && median < 0.02,
        "{} {median}",
        errs.len()
    );
    // Bad input: no intensity file.
    std::fs::remove_file(sim.join("intensity.npy")).unwrap();
    let o = pptof(&[
        "calibrate",
        "--in",
        sim.to_str().unwrap(),
        "--plane",
        &plane,
        "--out",
        cal.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("intensity.npy"));
}

/// `simulate` and `depth` draw progress bars on a terminal (util-linux's `script` gives
/// them one) and none when stderr is a pipe.
#[test]
fn simulate_and_depth_show_progress_on_a_terminal_only() {
    let dir = tempfile::tempdir().unwrap();
    let s = scene(dir.path());
    let sim = dir.path().join("sim");
    let bin = env!("CARGO_BIN_EXE_pptof");
    let delays = "12,14,16,18,20,22";
    let tty = |cmd: String| {
        let o = Command::new("script")
            .args(["-qec", &cmd, "/dev/null"])
            .output()
            .expect("script(1), from util-linux");
        let text = String::from_utf8_lossy(&o.stdout).into_owned();
        assert!(o.status.success(), "{text}");
        text
    };
    let text = tty(format!(
        "{bin} simulate --scene {s} --delays-ns {delays} --out {}",
        sim.display()
    ));
    assert!(
        text.contains("simulate [") && text.contains("6/6"),
        "{text}"
    );
    let text = tty(format!(
        "{bin} depth --in {} --out {}",
        sim.display(),
        dir.path().join("depth-tty").display()
    ));
    assert!(text.contains("depth [") && text.contains("3/3"), "{text}");
    let o = pptof(&[
        "depth",
        "--in",
        sim.to_str().unwrap(),
        "--out",
        dir.path().join("depth-pipe").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("depth ["), "{}", stderr(&o));
}

/// Saturation follows the camera's ADC: a 16-bit room (the shipped `room-16bit.toml` at 80
/// x 30 pixels over the same view, its long exposure putting taps past 12 bits) flags
/// nothing saturated at its own 16 bits, which `simulate` writes into `adc.toml`, while
/// judged at the board's 12 bits (`--saturation 8062`) every lit pixel is saturated, and
/// the JSON line and stderr say so.
#[test]
fn saturation_follows_the_camera_s_adc_and_an_all_saturated_frame_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("config/scenes/room-16bit.toml"))
        .unwrap()
        .replace("width = 640", "width = 80")
        .replace("height = 240", "height = 30");
    let scene = dir.path().join("room-16bit.toml");
    std::fs::write(&scene, text).unwrap();
    let sweep = dir.path().join("sweep");
    // Delays over 45 ns, more than the lobe spacing, so the room's far walls are told from
    // the target (a 9 ns window in a room is ambiguous, docs/depth.md).
    simulate(scene.to_str().unwrap(), &delay_list(0.0, 3.0, 16), &sweep);
    let adc = std::fs::read_to_string(sweep.join("adc.toml")).unwrap();
    assert!(adc.contains("adc_bits = 16"), "{adc}");
    let sum = pptof::io::npy::read(&sweep.join("intensity.npy")).unwrap();
    let brightest = sum.data.iter().fold(0.0f64, |m, &v| m.max(v));
    assert!(
        brightest > 2.0 * 4031.0,
        "the scene puts taps past 12 bits: {brightest}"
    );
    let run = |extra: &[&str], out: &str| {
        let out = dir.path().join(out);
        let mut args = vec![
            "depth",
            "--in",
            sweep.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let o = pptof(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        (v, stderr(&o))
    };
    let (own, err) = run(&[], "own");
    assert_eq!(own["saturation"]["pixels"], 0, "{own}");
    assert_eq!(own["saturation"]["all_lit_saturated"], false);
    assert!(
        own["saturation"]["from"]
            .as_str()
            .unwrap()
            .contains("16 bits"),
        "{own}"
    );
    assert!(own["validity"]["valid"].as_u64() > Some(0), "{own}");
    assert!(!err.contains("every lit pixel"), "{err}");
    let (board, err) = run(&["--saturation", "8062"], "board");
    assert_eq!(board["saturation"]["all_lit_saturated"], true, "{board}");
    assert_eq!(board["validity"]["valid"], 0, "{board}");
    assert!(
        err.contains("every lit pixel") && err.contains("adc.toml"),
        "{err}"
    );
}
