//! Calibration over a plane on the simulated bench recovers the model's curve and d_o.

use hw_sim::scene::SceneConfig;
use hw_sim::world::{Noise, World};
use pptof::depth::calibration::calibrate;
use std::path::Path;

const SCENE: &str = r#"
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
width = 64
height = 24
pixel_pitch_m = [100e-6, 100e-6]

[sensor]
read_noise_e = 5.0

[scene]
depth_offset_m = 4.5

[[object]]
kind = "plane"
point_m = [0.0, 0.0, 0.85]
normal = [0.0, 0.0, -1.0]
reflectivity = 0.8
"#;

#[test]
fn a_plane_sweep_recovers_the_curve_and_the_depth_offset() {
    let scene = SceneConfig::parse(SCENE, Path::new("plane.toml")).unwrap();
    let world = World::new(scene).unwrap();
    // Dense delays across the whole 50 ns range, on the delayer's grid.
    let delays: Vec<f64> = (0..=200).map(|i| i as f64 * 250e-12).collect();
    let sweep = world.sweep(&delays, Noise::Sensor, 3);
    let diff: Vec<f64> = sweep.diff.iter().map(|&v| v as f64).collect();
    let sum: Vec<f64> = sweep.sum.iter().map(|&v| v as f64).collect();
    // The geometric path, without d_o, as the known plane gives it.
    let geometric: Vec<f64> = world.pixels.truth_path_m.iter().map(|p| p - 4.5).collect();
    // Skip dark and saturated pixels (hw-sim's full scale: 2 (4095 - 64) DN).
    let cal = calibrate(&diff, &sum, &delays, &geometric, 20e-12, (100.0, 8062.0)).unwrap();
    assert_eq!(cal.pixels_used, 64 * 24);
    // The calibrated curve peaks at zero lag by convention; the model's peaks at x_m (the
    // LED and the threshold shift it a little), so the recovered offset is d_o + c x_m.
    let x_m = world.correlation.table(-5e-9, 1e-12, 10_001).peak_lag();
    let expect = 4.5 + x_m * pptof_base::units::SPEED_OF_LIGHT;
    println!(
        "d_o = {:.4} m, expected {expect:.4} m (scene 4.5 m, model peak at {:.1} ps)",
        cal.depth_offset_m,
        x_m * 1e12
    );
    assert!(
        (cal.depth_offset_m - expect).abs() < 0.005,
        "{}",
        cal.depth_offset_m
    );
    // And the curve is the model's, to the noise of the averaged bins.
    let (lo, hi) = cal.reference.domain();
    let mut se = 0.0;
    let n = 400;
    for k in 0..n {
        let x = lo + (hi - lo) * (k as f64 + 0.5) / n as f64;
        se += (cal.reference.eval(x) - world.correlation.eval(x + x_m)).powi(2);
    }
    let rms = (se / n as f64).sqrt();
    println!(
        "calibrated curve vs model: RMS difference {rms:.2e} over {:.1}..{:.1} ns",
        lo * 1e9,
        hi * 1e9
    );
    assert!(rms < 0.01, "{rms}");
}
