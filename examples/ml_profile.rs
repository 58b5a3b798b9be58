use hw_sim::rng::Rng;
use pptof::depth::delay_set::{delay_set, Scheme};
use pptof::depth::frame::{DepthFrame, Estimator, Samples, Scratch};
use pptof::depth::ml::{MlParams, MlPlan};
fn main() {
    let r = pptof::study::common::Source::LiFiMax.model().0;
    let m = 16;
    let (w, h) = (640, 240);
    let delays: Vec<f64> = delay_set(&Scheme::Uniform, m, 0.0, 10e-9, 50e-9)
        .unwrap()
        .iter()
        .map(|d| d.seconds())
        .collect();
    let n = w * h;
    let mut rng = Rng::new(7);
    let mut sweep = vec![0f32; m * n];
    for p in 0..n {
        let tau = -r.peak_lag() + (0.1 + 0.8 * rng.uniform()) * 10e-9;
        let a = 500.0 * (1.0 + rng.uniform());
        for (i, &s) in delays.iter().enumerate() {
            sweep[i * n + p] = (a * r.eval(s - tau) + 20.0 + 0.05 * a * rng.normal()) as f32;
        }
    }
    let plan = MlPlan::new(&r, &delays, &MlParams::default()).unwrap();
    eprintln!(
        "grid sizes {:?} min spacing {:e} lobe {:e}",
        plan.grid_sizes(),
        r.min_spacing(),
        r.main_lobe_width()
    );
    let est = Estimator::Ml(plan);
    let mut scratch = vec![Scratch::new(&est)];
    let mut out = DepthFrame::new(w, h);
    let reps: usize = std::env::args().nth(1).map_or(3, |s| s.parse().unwrap());
    let t = std::time::Instant::now();
    for _ in 0..reps {
        est.estimate_frame(Samples::F32(&sweep), None, None, &mut scratch, &mut out);
    }
    let s = t.elapsed().as_secs_f64() / reps as f64;
    eprintln!(
        "{:.2} ms/frame 1 thread, {:.2} Mpx/s, valid {:.3}",
        s * 1e3,
        n as f64 / s / 1e6,
        out.valid_fraction()
    );
}
