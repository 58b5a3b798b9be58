//! The forward model end to end: the Boehler bench, the correlation lobes, the pixel
//! contract m(s) = a C(s - tau) + b, noise and saturation.

use hw_sim::correlation::{Correlation, CorrelationTable};
use hw_sim::lifimax::LiFiMax;
use hw_sim::openvlc::OpenVlc;
use hw_sim::scene::SceneConfig;
use hw_sim::threshold::ThresholdCircuit;
use hw_sim::world::{Noise, World};
use pptof_base::geometry::Vec3;
use pptof_base::units::SPEED_OF_LIGHT;
use std::path::Path;

const BOEHLER: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../config/scenes/boehler-25cm.toml"
);

fn boehler() -> World {
    World::new(SceneConfig::load(Path::new(BOEHLER)).unwrap()).unwrap()
}

/// A small scene built from the Boehler file with edits, to keep tests fast.
fn small_scene(edit: impl Fn(String) -> String) -> World {
    let text = std::fs::read_to_string(BOEHLER).unwrap();
    let text = text
        .replace("width = 640", "width = 64")
        .replace("height = 240", "height = 24");
    let text = edit(text);
    World::new(SceneConfig::parse(&text, Path::new("edited.toml")).unwrap()).unwrap()
}

fn centre_circuit() -> ThresholdCircuit {
    ThresholdCircuit {
        volts_per_unit: 1.0,
        threshold_v: 0.0,
        amplitude_v: 1.8,
        noise_v: 0.0,
        jitter_s: 0.0,
        seed: 0,
    }
}

#[test]
fn boehler_centre_is_25_cm_and_one_path_checks_by_hand() {
    let w = boehler();
    let p = &w.pixels;
    let (width, height) = (p.width, p.height);
    assert_eq!((width, height), (640, 240));
    // The four pixels around the optical axis see the star's hub, 25 cm away.
    for (col, row) in [(319, 119), (320, 119), (319, 120), (320, 120)] {
        let i = row * width + col;
        assert!(p.hit[i]);
        assert!(
            (p.truth_depth_m[i] - 0.25).abs() < 1e-3,
            "{}",
            p.truth_depth_m[i]
        );
    }
    // Pixel (320, 120) by hand: camera frame ray (0.5 p / f, 0.5 p / f, 1); the camera looks
    // along world +z with world y up, so camera x is world -x and camera y is world -y.
    let k = 0.5 * 10e-6 / 0.025;
    let dir = Vec3::new(-k, -k, 1.0);
    let r = Vec3::new(0.07, 0.215, 0.60);
    let e = Vec3::new(0.05, 0.473, 0.563);
    let t = r + dir * 0.25; // the hub plane is z = 0.85, 0.25 m ahead
    let path = (e - t).norm() + (t - r).norm() + 6.0;
    let i = 120 * width + 320;
    assert!(
        (p.truth_path_m[i] - path).abs() < 1e-12,
        "{} vs {path}",
        p.truth_path_m[i]
    );
    assert!((p.tau_s[i] - path / SPEED_OF_LIGHT).abs() < 1e-20);
    // The numbers, for the record: |E - T| = 0.3864 m, |T - R| = 0.25 m.
    assert!(((e - t).norm() - 0.3864).abs() < 1e-3);
}

#[test]
fn boehler_gaps_show_the_back_disc() {
    let w = boehler();
    let p = &w.pixels;
    let front = p
        .truth_depth_m
        .iter()
        .filter(|&&d| (d - 0.25).abs() < 1e-9)
        .count();
    let back = p
        .truth_depth_m
        .iter()
        .filter(|&&d| (d - 0.27).abs() < 1e-9)
        .count();
    let wall = p
        .truth_depth_m
        .iter()
        .filter(|&&d| (d - 0.40).abs() < 1e-9)
        .count();
    // The view (6.4 x 2.4 cm at 25 cm) lies inside the 5 cm star: spokes and gaps only,
    // plus the side walls seen by oblique rays.
    assert_eq!(wall, 0);
    assert!(front > 40_000 && back > 40_000, "front {front} back {back}");
    assert!(p.hit.iter().all(|&h| h));
}

/// Ideal Manchester (±1) autocorrelation for random bits: 1 - 3|x|/T to |x| = T/2, then
/// rising linearly to 0 at |x| = T.
fn manchester_triangle(x: f64, t: f64) -> f64 {
    let a = x.abs() / t;
    if a <= 0.5 {
        1.0 - 3.0 * a
    } else if a <= 1.0 {
        -0.5 + (a - 0.5)
    } else {
        0.0
    }
}

#[test]
fn openvlc_main_lobe_has_the_width_manchester_and_the_led_predict() {
    let src = OpenVlc::default();
    let light = src.light();
    let c = Correlation::new(&light, &centre_circuit().reference(&light));
    let table = c.table(-700e-9, 1e-9, 1401);
    let fwhm = table.main_lobe_fwhm().unwrap();
    // Prediction: the reference is the drive delayed by the LED's median delay tau ln 2 and
    // the light is the drive through h_LED, so C(x) = int h(v) R(x + tau ln2 - v) dv with R
    // the triangle above. Evaluate it by quadrature.
    let (t, tau) = (1.0 / src.bit_rate_hz, src.led_tau_s);
    let predict = |x: f64| {
        let dv = tau / 200.0;
        (0..4000)
            .map(|k| {
                let v = (k as f64 + 0.5) * dv;
                (-v / tau).exp() / tau * manchester_triangle(x + tau * 2f64.ln() - v, t) * dv
            })
            .sum::<f64>()
    };
    let pred = CorrelationTable {
        x0: -700e-9,
        h: 1e-9,
        values: (0..1401)
            .map(|i| predict(-700e-9 + i as f64 * 1e-9))
            .collect(),
    };
    let pred_fwhm = pred.main_lobe_fwhm().unwrap();
    // Without the LED the width would be T/3 = 333 ns; the LED widens it (367 ns at tau = 50 ns).
    assert!(
        pred_fwhm > t / 3.0 && pred_fwhm < 1.15 * t / 3.0,
        "{pred_fwhm}"
    );
    // The random 1024-bit record differs from the infinite-record prediction by a few %.
    assert!(
        (fwhm / pred_fwhm - 1.0).abs() < 0.03,
        "simulated {fwhm}, predicted {pred_fwhm}"
    );
    // The peak has the height 1 - 3 tau ln2 / T and sits near zero lag.
    let peak = table.values.iter().copied().fold(0.0, f64::max);
    assert!(
        (peak - (1.0 - 3.0 * tau * 2f64.ln() / t)).abs() < 0.02,
        "{peak}"
    );
    assert!(
        table.peak_lag().abs() < 5e-9,
        "peak at {}",
        table.peak_lag()
    );
}

#[test]
fn lifimax_main_lobe_is_at_least_ten_times_narrower() {
    let ovlc = {
        let light = OpenVlc::default().light();
        Correlation::new(&light, &centre_circuit().reference(&light))
            .table(-700e-9, 1e-9, 1401)
            .main_lobe_fwhm()
            .unwrap()
    };
    let src = LiFiMax {
        symbols: 512,
        ..LiFiMax::default()
    };
    let light = src.light();
    let lifi = Correlation::new(&light, &centre_circuit().reference(&light))
        .table(-40e-9, 20e-12, 4001)
        .main_lobe_fwhm()
        .unwrap();
    // The central carrier lobe is about half a carrier period wide (10 ns at 50 MHz).
    assert!(
        lifi > 0.3 / src.carrier_hz && lifi < 0.7 / src.carrier_hz,
        "{lifi}"
    );
    assert!(ovlc / lifi >= 10.0, "OpenVLC {ovlc} s, LiFiMAX {lifi} s");
}

#[test]
fn noiseless_pixels_obey_the_contract_m_equals_a_c_of_s_minus_tau_plus_b() {
    let w = small_scene(|t| t.replace("ambient_w_per_m2 = 0.0", "ambient_w_per_m2 = 0.05"));
    let delays: Vec<f64> = (0..8).map(|j| j as f64 * 6.25e-9).collect();
    let sweep = w.sweep(&delays, Noise::None, 0);
    let n = w.pixels.width * w.pixels.height;
    let duty = w.correlation.duty();
    for i in (0..n).step_by(37) {
        let a = w.pixels.signal_e[i];
        let b = w.pixels.ambient_e[i] * (2.0 * duty - 1.0);
        assert!(a > 0.0);
        for (j, &s) in delays.iter().enumerate() {
            let m = sweep.diff[j * n + i] as f64;
            let expect = a * w.correlation.eval(s - w.pixels.tau_s[i]) + b;
            assert!(
                (m - expect).abs() < 1e-4 * a,
                "pixel {i} delay {s}: {m} vs {expect}"
            );
            let sum = sweep.sum[j * n + i] as f64;
            assert!((sum - (a + w.pixels.ambient_e[i])).abs() < 1e-3 * a);
        }
    }
}

#[test]
fn extra_echoes_add_their_own_correlation() {
    let plain = small_scene(|t| t);
    let echo =
        small_scene(|t| format!("{t}\n[[multipath]]\nextra_path_m = 3.0\nrelative_gain = 0.25\n"));
    let delays = [0.0, 20e-9, 40e-9];
    let a = plain.sweep(&delays, Noise::None, 0);
    let b = echo.sweep(&delays, Noise::None, 0);
    let n = 64 * 24;
    let i = 12 * 64 + 32;
    for (j, &s) in delays.iter().enumerate() {
        let e0 = plain.pixels.signal_e[i];
        let tau = plain.pixels.tau_s[i] + 3.0 / SPEED_OF_LIGHT;
        let expect = a.diff[j * n + i] as f64 + 0.25 * e0 * plain.correlation.eval(s - tau);
        assert!(
            (b.diff[j * n + i] as f64 - expect).abs() < 1e-3,
            "delay {s}"
        );
    }
}

#[test]
fn a_pixel_without_return_is_pure_read_noise_around_zero() {
    // Point the lamp away: no pixel gets signal, every one is read noise only.
    let w =
        small_scene(|t| t.replace("aim_m = [0.07, 0.215, 0.85]", "aim_m = [0.05, 0.473, -1.0]"));
    assert!(w.pixels.signal_e.iter().all(|&e| e == 0.0));
    let delays: Vec<f64> = (0..16).map(|j| j as f64 * 3e-9).collect();
    let sweep = w.sweep(&delays, Noise::Sensor, 7);
    let xs: Vec<f64> = sweep.diff.iter().map(|&v| v as f64).collect();
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
    // Two taps of 5 e- read noise at 1 e-/DN, quantised: sqrt(2 (25 + 1/12)) = 7.08 DN.
    assert!(mean.abs() < 0.2, "mean {mean}");
    assert!((sd - 7.08).abs() < 0.2, "sd {sd}");
    assert!(sweep.sum.iter().all(|v| v.is_finite()));
}

#[test]
fn a_saturated_pixel_clips_both_taps_at_full_scale() {
    let w = small_scene(|t| t.replace("transmit_power_w = 3e-3", "transmit_power_w = 100.0"));
    let sweep = w.sweep(&[10e-9, 30e-9], Noise::Sensor, 1);
    let full = 2.0 * (4095.0 - 64.0);
    // Both taps at 4095: A + B pinned at full scale, A - B compressed to exactly 0.
    assert!(sweep.sum.iter().all(|&v| v as f64 == full));
    assert!(sweep.diff.iter().all(|&v| v == 0.0));
}

#[test]
fn awgn_mode_meets_the_stated_snr_and_nothing_is_nan() {
    let w = small_scene(|t| t);
    let delays: Vec<f64> = (0..16).map(|j| j as f64 * 3e-9).collect();
    let clean = w.sweep(&delays, Noise::None, 0);
    for snr_db in [-30.0, 0.0, 20.0, 100.0] {
        let noisy = w.sweep(&delays, Noise::AwgnSnrDb(snr_db), 11);
        assert!(noisy.diff.iter().chain(&noisy.sum).all(|v| v.is_finite()));
        let (mut sig, mut err) = (0.0, 0.0);
        for k in 0..clean.diff.len() {
            sig += (clean.diff[k] as f64).powi(2);
            err += (noisy.diff[k] as f64 - clean.diff[k] as f64).powi(2);
        }
        let measured = 10.0 * (sig / err).log10();
        // 16 x 1536 samples estimate the SNR to a few hundredths of a dB; at 100 dB the f32
        // rounding of the samples (about -150 dB) does not show.
        assert!(
            (measured - snr_db).abs() < 0.1,
            "stated {snr_db} dB, measured {measured} dB"
        );
    }
}

#[test]
fn a_threshold_outside_the_rpd_swing_is_a_clear_error() {
    let text = std::fs::read_to_string(BOEHLER)
        .unwrap()
        .replace("threshold_v = 0.0", "threshold_v = 1.4");
    let e = World::new(SceneConfig::parse(&text, Path::new("th.toml")).unwrap())
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("th.toml:18: `reference.threshold_v` = 1.4"),
        "{e}"
    );
    assert!(e.contains("never toggle"), "{e}");
}

/// `[camera] subpixels = N`: each pixel integrates N x N sub-rays. The centre ray still
/// gives the truth; the light adds up to what one ray per pixel collects; pixels across
/// the star's edges hold more than one echo and are marked mixed, the others not; one
/// sub-ray per pixel renders exactly as before.
#[test]
fn sub_rays_integrate_the_footprint_and_mark_the_edges_mixed() {
    // Pixels of 100 um, so the 64x24 frame sees the star's spokes and rim.
    let wide = |t: String| {
        t.replace(
            "pixel_pitch_m = [10e-6, 10e-6]",
            "pixel_pitch_m = [100e-6, 100e-6]",
        )
    };
    let with = |n: usize| {
        small_scene(move |t| wide(t).replace("[camera]\n", &format!("[camera]\nsubpixels = {n}\n")))
    };
    let (one, four) = (small_scene(wide), with(4));
    assert_eq!(
        with(1).pixels,
        one.pixels,
        "subpixels = 1 is today's render"
    );
    assert!(one.pixels.echoes.is_empty() && one.pixels.mixed.is_empty());
    let p = &four.pixels;
    assert_eq!(p.truth_path_m, one.pixels.truth_path_m);
    assert_eq!(p.echo_start.len(), p.width * p.height + 1);
    let mixed = p.mixed.iter().filter(|&&m| m).count();
    assert!(
        mixed > 20 && mixed < p.mixed.len() / 3,
        "{mixed} mixed pixels"
    );
    let total = |px: &hw_sim::world::PixelMap| px.signal_e.iter().sum::<f64>();
    let ratio = total(p) / total(&one.pixels);
    assert!((ratio - 1.0).abs() < 0.05, "light {ratio} of one ray's");
    for i in 0..p.mixed.len() {
        let echoes = &p.echoes[p.echo_start[i] as usize..p.echo_start[i + 1] as usize];
        let e: f64 = echoes.iter().map(|x| x.1).sum();
        assert!((e - p.signal_e[i]).abs() <= 1e-9 * e.max(1.0));
        assert_eq!(p.mixed[i], echoes.len() > 1, "pixel {i}");
        if p.mixed[i] {
            let (lo, hi) = echoes
                .iter()
                .fold((f64::INFINITY, 0f64), |(a, b), x| (a.min(x.0), b.max(x.0)));
            assert!((hi - lo) * SPEED_OF_LIGHT > hw_sim::world::MERGE_M);
        }
    }
    // A mixed pixel's A - B is its echoes' sum: with two echoes no single delay fits.
    let r = four.renderer(0.0, 50e-9);
    let sensor = four.sensor.ideal();
    let (mut a, mut b) = (vec![0.0; p.mixed.len()], vec![0.0; p.mixed.len()]);
    four.render_taps(&r, 20e-9, &sensor, 1, &mut a, &mut b);
    let i = p.mixed.iter().position(|&m| m).unwrap();
    let echoes = &p.echoes[p.echo_start[i] as usize..p.echo_start[i + 1] as usize];
    let want: f64 = echoes
        .iter()
        .map(|&(tau, e)| e * r.table.eval(20e-9 - tau))
        .sum();
    assert!(((a[i] - b[i]) * sensor.electrons_per_dn - want).abs() < 1e-6 * want.abs().max(1.0));
}

/// The board's exposure scales the light: a noiseless frame at 2 ms of a 5 ms scene
/// collects 0.4 of its electrons in both taps (black level aside), and at the scene's own
/// exposure it is the frame the pixel map gives.
#[test]
fn a_shorter_exposure_collects_proportionally_less_light() {
    let w = small_scene(|t| t);
    let r = w.renderer(0.0, 50e-9);
    let ideal = w.sensor.ideal();
    let n = w.pixels.width * w.pixels.height;
    let render = |exposure_s: f64| {
        let sensor = hw_sim::pixel::Sensor {
            exposure_s,
            quantize: false,
            ..ideal.clone()
        };
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        w.render_taps(&r, 22e-9, &sensor, 1, &mut a, &mut b);
        (a, b, sensor.black_level_dn)
    };
    let (a5, b5, black) = render(w.sensor.exposure_s);
    let (a2, b2, _) = render(w.sensor.exposure_s * 0.4);
    let lit = (0..n).filter(|&i| a5[i] - black > 1.0).count();
    assert!(lit > n / 4, "{lit} of {n} pixels lit");
    for i in 0..n {
        for (full, short) in [(a5[i], a2[i]), (b5[i], b2[i])] {
            let want = 0.4 * (full - black);
            assert!(
                ((short - black) - want).abs() <= 1e-9 * full.abs().max(1.0),
                "pixel {i}"
            );
        }
    }
}

/// Every shipped scene builds its world, and each room scene's optical axis meets its
/// target where the file's comment says: the centre pixel's total path (lamp -> target ->
/// camera, with d_o) is the "target front" figure of its header, to the comment's 0.1 ns.
#[test]
fn every_shipped_scene_builds_and_the_rooms_say_their_target_paths_right() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes");
    let mut rooms = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let path = e.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        let world = World::new(SceneConfig::parse(&text, &path).unwrap())
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let Some(stated) = text
            .split("target front ")
            .nth(1)
            .and_then(|r| r.split(" ns").next())
            .and_then(|v| v.parse::<f64>().ok())
        else {
            continue;
        };
        rooms += 1;
        let p = &world.pixels;
        // The centre of the image lies between pixels: the four around it straddle the
        // optical axis; their mean path is the axis's to well below 0.1 ns.
        let (w, h) = (p.width, p.height);
        let around = [
            (h / 2 - 1) * w + w / 2 - 1,
            (h / 2 - 1) * w + w / 2,
            (h / 2) * w + w / 2 - 1,
            (h / 2) * w + w / 2,
        ];
        assert!(around.iter().all(|&i| p.hit[i]), "{}", path.display());
        let ns =
            around.iter().map(|&i| p.truth_path_m[i]).sum::<f64>() / 4.0 / SPEED_OF_LIGHT * 1e9;
        assert!(
            (ns - stated).abs() < 0.06,
            "{}: the axis's path is {ns:.3} ns, the header says {stated}",
            path.display()
        );
    }
    assert_eq!(rooms, 8, "the shipped room scenes");
}
