//! The depth stage on a 640x240 frame: seconds per frame for every estimator at M = 16
//! and M = 4, with the error it reaches (RMSE / CRLB, printed before the timings).
//!
//! Frames are synthetic and exact to the model: the LiFiMAX correlation curve from hw-sim,
//! uniform delays over a 10 ns window (the lobe is 6.7 ns wide), per-pixel random delays
//! with the peak inside the window, random gain, AWGN at 40 dB measurement SNR.

use criterion::{criterion_group, criterion_main, Criterion};
use pptof::depth::crlb::crlb_path;
use pptof::depth::delay_set::{delay_set, Scheme};
use pptof::depth::frame::{DepthFrame, Estimator, Samples, Scratch, Sigma};
use pptof::depth::matched_filter::PaperPlan;
use pptof::depth::ml::{MlParams, MlPlan};
use pptof::depth::parametric::{fit, Model};
use pptof::depth::reference::ReferenceCurve;
use pptof::depth::{Offset, Validity};
use pptof_base::rng::Rng;
use pptof_base::units::SPEED_OF_LIGHT;
use std::hint::black_box;

const W: usize = 640;
const H: usize = 240;
const SNR_DB: f64 = 40.0;

fn reference() -> ReferenceCurve {
    pptof::study::common::Source::LiFiMax.model().0
}

struct Frame {
    delays: Vec<f64>,
    sweep: Vec<f32>,
    truth: Vec<f64>,
    crlb: Vec<f64>,
    sigma: Vec<f64>,
}

fn frame(r: &ReferenceCurve, m: usize) -> Frame {
    let delays: Vec<f64> = delay_set(&Scheme::Uniform, m, 0.0, 10e-9, 50e-9)
        .unwrap()
        .iter()
        .map(|d| d.seconds())
        .collect();
    let n = W * H;
    let mut rng = Rng::new(7);
    let mut f = Frame {
        sweep: vec![0.0; m * n],
        truth: vec![0.0; n],
        crlb: vec![0.0; n],
        sigma: vec![0.0; n],
        delays: delays.clone(),
    };
    for p in 0..n {
        let tau = -r.peak_lag() + (0.1 + 0.8 * rng.uniform()) * 10e-9;
        let a = 500.0 * (1.0 + rng.uniform());
        let clean: Vec<f64> = delays.iter().map(|&s| a * r.eval(s - tau) + 20.0).collect();
        let power = clean.iter().map(|v| v * v).sum::<f64>() / m as f64;
        let sigma = (power / 10f64.powf(SNR_DB / 10.0)).sqrt();
        for (i, c) in clean.iter().enumerate() {
            f.sweep[i * n + p] = (c + sigma * rng.normal()) as f32;
        }
        f.truth[p] = tau * SPEED_OF_LIGHT;
        f.sigma[p] = sigma;
        f.crlb[p] = crlb_path(r, &delays, tau, a, sigma, Offset::Free).unwrap();
    }
    f
}

fn estimators(r: &ReferenceCurve, delays: &[f64]) -> Vec<(&'static str, Estimator)> {
    let params = MlParams::default();
    // The daemon's estimator with the distant-hypothesis test over `range` (s).
    let model = |range: Option<(f64, f64)>| {
        Estimator::Ml(
            MlPlan::new(
                r,
                delays,
                &MlParams {
                    fit_false_alarm: Some(1e-4),
                    distant_false_alarm: Some(1e-6),
                    distant_range_s: range,
                    ..MlParams::default()
                },
            )
            .unwrap(),
        )
    };
    let mut out = vec![
        (
            "ml",
            Estimator::Ml(MlPlan::new(r, delays, &params).unwrap()),
        ),
        // The daemon's default: sigma per pixel from the noise model (here the frame's
        // true sigma) and the fit test for mixed pixels.
        (
            "ml-model",
            Estimator::Ml(
                MlPlan::new(
                    r,
                    delays,
                    &MlParams {
                        fit_false_alarm: Some(1e-4),
                        ..MlParams::default()
                    },
                )
                .unwrap(),
            ),
        ),
        // With the distant-hypothesis test as the daemon runs it when no surfaces are
        // stated (every lag the reference covers is a rival), and with the surfaces stated
        // (`[depth] surfaces_m`) as the frame's paths: the window and half a lobe either side.
        ("ml-model-distant", model(None)),
        (
            "ml-model-stated",
            model(Some((
                delays[0] - 0.5 * r.main_lobe_width(),
                delays[delays.len() - 1] + 0.5 * r.main_lobe_width(),
            ))),
        ),
        (
            "paper",
            Estimator::Paper(PaperPlan::new(r, delays, Offset::Free).unwrap()),
        ),
    ];
    let reach = 10e-9 + 0.5 * r.main_lobe_width();
    for (name, model) in [
        ("gaussian", Model::Gaussian),
        ("sines", Model::Sines),
        ("fourier", Model::Fourier),
    ] {
        let f = fit(model, r, r.peak_lag() - reach, r.peak_lag() + reach).unwrap();
        let curve = f.reference(4096).unwrap();
        out.push((
            name,
            Estimator::Ml(MlPlan::new(&curve, delays, &params).unwrap()),
        ));
    }
    out
}

fn depth(c: &mut Criterion) {
    let r = reference();
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get());
    let mut table =
        String::from("estimator  M   seconds/frame(1 run)  Mpixel/s  RMSE/CRLB  valid\n");
    for m in [16, 4] {
        let f = frame(&r, m);
        let mut g = c.benchmark_group(format!("depth 640x240 M={m}"));
        g.sample_size(10);
        for (name, est) in estimators(&r, &f.delays) {
            let sigma = match name {
                "ml-model" | "ml-model-distant" | "ml-model-stated" => Sigma::PerPixel(&f.sigma),
                _ => Sigma::Residual,
            };
            let mut scratch: Vec<Scratch> = (0..threads).map(|_| Scratch::new(&est)).collect();
            let mut out = DepthFrame::new(W, H);
            let t = std::time::Instant::now();
            est.estimate_frame(Samples::F32(&f.sweep), None, sigma, &mut scratch, &mut out);
            let secs = t.elapsed().as_secs_f64();
            let (mut se, mut cb, mut valid) = (0.0, 0.0, 0usize);
            for p in 0..W * H {
                if out.validity[p] == Validity::Valid as u8 {
                    valid += 1;
                    se += (out.path_m[p] - f.truth[p]).powi(2);
                    cb += f.crlb[p].powi(2);
                }
            }
            table.push_str(&format!(
                "{name:9} {m:2}   {secs:10.4}            {:8.1}  {:9.3}  {:.4}\n",
                (W * H) as f64 / secs / 1e6,
                (se / cb).sqrt(),
                valid as f64 / (W * H) as f64
            ));
            g.bench_function(name, |b| {
                b.iter(|| {
                    est.estimate_frame(Samples::F32(&f.sweep), None, sigma, &mut scratch, &mut out);
                    black_box(&out.path_m);
                })
            });
        }
        // What the daemon does before the estimator with the noise model: each pixel's
        // sigma from the mean of its A + B over the M planes, and the light test.
        let model = pptof::depth::noise::SensorNoise::default();
        let sum: Vec<f32> = (0..m * W * H).map(|k| 128.0 + (k % 4000) as f32).collect();
        let mut sigma = vec![0.0; W * H];
        g.bench_function("light_map", |b| {
            b.iter(|| black_box(model.light_map(&sum, 1, 1e-6, &mut sigma)))
        });
        g.finish();
    }
    eprintln!("\n{table}");
}

criterion_group!(benches, depth);
criterion_main!(benches);
