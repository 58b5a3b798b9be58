//! Fig. 13: the Boehler star at 25 cm on the simulated bench with M = 4 uniform delays:
//! depth image, point cloud, error map; worst-case and median error against the paper's
//! 20 mm worst case. Both lamps: the default OpenVLC bench and its LiFiMAX version.

use super::common::estimate_simulated;
use super::output::{image_plot, num, paper_table, Csv, OutputError};
use super::progress::Progress;
use super::Size;
use crate::depth::accuracy::{Accuracy, Outputs, Truth};
use crate::depth::geometry::{Bistatic, PixelRays};
use crate::depth::reference::ReferenceCurve;
use crate::depth::Validity;
use hw_sim::scene::SceneConfig;
use hw_sim::world::{Noise, World};
use std::path::Path;

/// Columns of `scene.csv`.
pub const COLUMNS: [&str; 15] = [
    "lamp",
    "m",
    "delays_ns",
    "valid_fraction",
    "median_abs_error_m",
    "worst_abs_error_m",
    "p95_abs_error_m",
    "median_crlb_m",
    "paper_worst_m",
    "unlit_valid",
    "lit_valid_fraction",
    "path_within_3crlb",
    "path_within_4crlb",
    "path_beyond_5crlb",
    "p99_abs_error_m",
];

const OPENVLC: &str = include_str!("../../config/scenes/boehler-25cm.toml");
const LIFIMAX: &str = include_str!("../../config/scenes/lifimax-25cm.toml");

/// Length: one study's steps in order (render both benches, estimate, score against truth,
/// tabulate, plot).
pub fn run(out: &Path, size: Size, seed: u64) -> Result<String, OutputError> {
    let shrink = |t: &str| match size {
        Size::Tiny => t
            .replace("width = 640", "width = 64")
            .replace("height = 240", "height = 24")
            .replace(
                "pixel_pitch_m = [10e-6, 10e-6]",
                "pixel_pitch_m = [100e-6, 100e-6]",
            ),
        _ => t.to_string(),
    };
    let runs: [(&str, &str, Vec<f64>); 3] = [
        ("openvlc", OPENVLC, vec![0.0, 12.5, 25.0, 37.5]),
        ("lifimax", LIFIMAX, vec![19.0, 21.0, 23.0, 25.0]),
        (
            "lifimax",
            LIFIMAX,
            (0..16).map(|i| 17.5 + 0.6 * i as f64).collect(),
        ),
    ];
    let mut csv = Csv::new(&COLUMNS);
    let mut progress = Progress::new("scene", runs.len());
    // (lamp, M, valid fraction, median, p99 and worst |z error|, within 3 CRLB) per run.
    let mut results = Vec::new();
    let mut lines = String::new();
    for (k, (lamp, text, delays_ns)) in runs.iter().enumerate() {
        let cfg = SceneConfig::parse(&shrink(text), Path::new(&format!("{lamp}-25cm.toml")))
            .map_err(|e| OutputError {
                path: out.into(),
                detail: e.to_string(),
            })?;
        let world = World::new(cfg.clone()).map_err(|e| OutputError {
            path: out.into(),
            detail: e.to_string(),
        })?;
        let delays: Vec<f64> = delays_ns.iter().map(|d| d * 1e-9).collect();
        let sweep = world.sweep(&delays, Noise::Sensor, seed);
        let window = world.source.default_window();
        let t = world
            .correlation
            .table(-0.5 * window, 10e-12, (window / 10e-12) as usize + 1);
        let reference =
            ReferenceCurve::new((0..t.values.len()).map(|i| t.lag(i)).collect(), t.values)
                .map_err(|e| OutputError {
                    path: out.into(),
                    detail: e.to_string(),
                })?;
        let (w, h) = (world.pixels.width, world.pixels.height);
        // The sensor model of the scene's own sensor (its A + B has the black level
        // removed), with the light test.
        let frame = estimate_simulated(&world, &reference, &delays, &sweep, 1);
        let cam = world.camera.clone();
        let rays = PixelRays {
            width: w,
            height: h,
            focal_px: (
                cam.focal_length / cam.pitch.0,
                cam.focal_length / cam.pitch.1,
            ),
            principal: cam.principal_point,
            axes: cam.axes,
        };
        let geo = Bistatic {
            emitter: cfg.emitter.position_m,
            camera: cam.position,
        };
        let d_o = cfg.scene.depth_offset_m;
        let mut depth = vec![f64::NAN; w * h];
        let mut err = vec![f64::NAN; w * h];
        let mut errs = Vec::new();
        let mut cloud = Vec::new();
        for row in 0..h {
            for col in 0..w {
                let i = row * w + col;
                if frame.validity[i] != Validity::Valid as u8 {
                    continue;
                }
                if let Ok(p) = geo.point(frame.path_m[i] - d_o, rays.direction(col, row)) {
                    depth[i] = rays.depth(cam.position, p);
                    err[i] = depth[i] - world.pixels.truth_depth_m[i];
                    errs.push(err[i].abs());
                    cloud.push((p, frame.amplitude[i] as f32));
                }
            }
        }
        errs.sort_by(f64::total_cmp);
        let pick = |q: f64| {
            errs.get(((errs.len() as f64 - 1.0) * q) as usize)
                .copied()
                .unwrap_or(f64::NAN)
        };
        let mut crlbs: Vec<f64> = frame
            .crlb_m
            .iter()
            .copied()
            .filter(|c| c.is_finite())
            .collect();
        crlbs.sort_by(f64::total_cmp);
        let med_crlb = crlbs.get(crlbs.len() / 2).copied().unwrap_or(f64::NAN);
        let lit: Vec<bool> = world.pixels.signal_e.iter().map(|&e| e > 0.0).collect();
        let mut acc = Accuracy::default();
        acc.add(
            Outputs {
                validity: &frame.validity,
                path_m: &frame.path_m,
                crlb_m: &frame.crlb_m,
                depth_m: Some(&depth),
            },
            Truth {
                path_m: &world.pixels.truth_path_m,
                depth_m: &world.pixels.truth_depth_m,
                hit: &world.pixels.hit,
                lit: &lit,
                mixed: None,
            },
        );
        let [w3, w4, b5] = acc.crlb_fractions().map(|f| f.unwrap_or(f64::NAN));
        let tag = format!("{lamp}_m{}", delays.len());
        let valid = errs.len() as f64 / (w * h) as f64;
        csv.push(vec![
            lamp.to_string(),
            delays.len().to_string(),
            delays_ns
                .iter()
                .map(|d| format!("{d}"))
                .collect::<Vec<_>>()
                .join(" "),
            num(valid),
            num(pick(0.5)),
            num(errs.last().copied().unwrap_or(f64::NAN)),
            num(pick(0.95)),
            num(med_crlb),
            num(0.020),
            acc.unlit_valid.to_string(),
            num(acc.lit_valid_fraction().unwrap_or(f64::NAN)),
            num(w3),
            num(w4),
            num(b5),
            num(acc.quantile(0.99).unwrap_or(f64::NAN)),
        ]);
        image_plot(
            &out.join(format!("depth_{tag}.png")),
            &format!("{lamp}, M = {}: depth z", delays.len()),
            "m",
            w,
            h,
            &depth,
        )?;
        image_plot(
            &out.join(format!("error_{tag}.png")),
            &format!("{lamp}, M = {}: depth error", delays.len()),
            "m",
            w,
            h,
            &err,
        )?;
        let world_frame = crate::io::ply::CloudFrame::World;
        let cloud_path = out.join(format!("cloud_{tag}.ply"));
        crate::io::ply::write_ply(&cloud_path, world_frame, &cloud).map_err(|e| OutputError {
            path: out.join(format!("cloud_{tag}.ply")),
            detail: e.to_string(),
        })?;
        lines.push_str(&format!(
            "- {lamp}, M = {} ({} ns): {:.0} % valid, median |error| {:.1} mm, 95th percentile {:.1} mm, worst {:.1} mm \
             (the paper: 20 mm worst case); {} unlit pixels valid, {:.2} % of lit pixels valid, {:.2} % of paths within \
             3 CRLB. ![depth_{tag}.png](depth_{tag}.png) ![error_{tag}.png](error_{tag}.png)\n",
            delays.len(),
            delays_ns.iter().map(|d| format!("{d}")).collect::<Vec<_>>().join(", "),
            100.0 * valid,
            1e3 * pick(0.5),
            1e3 * pick(0.95),
            1e3 * errs.last().copied().unwrap_or(f64::NAN),
            acc.unlit_valid,
            100.0 * acc.lit_valid_fraction().unwrap_or(f64::NAN),
            100.0 * w3,
        ));
        let _ = k;
        results.push((
            lamp,
            delays.len(),
            valid,
            pick(0.5),
            acc.quantile(0.99),
            errs.last().copied(),
            w3,
        ));
        progress.tick();
    }
    csv.write(&out.join("scene.csv"))?;
    let mm = |v: Option<f64>| {
        v.filter(|v| v.is_finite())
            .map_or("-".into(), |v| format!("{:.1} mm", v * 1e3))
    };
    let rows: Vec<[String; 5]> = results
        .iter()
        .filter(|r| r.1 == 4)
        .map(|&(lamp, m, valid, median, p99, worst, w3)| {
            let realistic = results
                .iter()
                .find(|r| r.0 == lamp && r.1 > m)
                .map_or("-".into(), |r| {
                    format!("M = {}: worst {}, p99 {}, median {}", r.1, mm(r.5), mm(r.4), mm(Some(r.3)))
                });
            let verdict = match worst {
                _ if valid == 0.0 => "not reproduced: no valid pixel (the lobe is too wide for the window)".into(),
                Some(x) if x <= 0.020 => "reproduced: worst within 20 mm".to_string(),
                Some(x) => format!(
                    "not reproduced: worst {:.0} mm; {:.1} % of valid paths within 3 of their reported CRLB",
                    x * 1e3,
                    100.0 * w3
                ),
                None => "not reproduced: no valid pixel".into(),
            };
            [
                format!("{lamp} bench, Boehler star at 25 cm"),
                "worst 20 mm (M = 4 uniform, real bench)".into(),
                format!("M = 4: worst {}, p99 {}, median {}, {:.0} % valid", mm(worst), mm(p99), mm(Some(median)), 100.0 * valid),
                realistic,
                verdict,
            ]
        })
        .collect();
    let table = paper_table(&rows);
    Ok(format!(
        "# scene (Fig. 13)\n\nThe Boehler star 25 cm from the camera on the simulated bench (the paper's geometry), \
         sensor noise (shot, read, 12-bit ADC), `ml` with the model's reference and the sensor noise model \
         (light test and correlation test at 1e-6 per pixel, fit test at 1e-4), depth by eq. 22. Flagged pixels \
         (no light: the spokes' shadow; no signal: a modulation too faint or a lobe too wide for the window) are \
         left out of the errors and drawn grey. Table: `scene.csv`; point clouds: `cloud_*.ply`.\n\n## Against the paper\n\n\
         The paper's setting is its own: four uniform delays; the realistic column adds delays (16). A real \
         bench's worst case is not a simulated one's; what the simulation can check is that each valid pixel is \
         where its reported bound says (`path_within_3crlb`, the confidence figures).\n\n{table}\n{lines}"
    ))
}
