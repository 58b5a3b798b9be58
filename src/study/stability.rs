//! The extreme-case table: every stiff or degenerate input, each estimator's answer, and
//! whether it is within 3x the CRLB or flagged, with the flag's reason. A row that is
//! neither is a bug to fix, not a row to hide: `ok` must be true everywhere.

use super::common::{measure, Source};
use super::output::{num, Csv, OutputError};
use super::Size;
use crate::depth::crlb::crlb_path;
use crate::depth::geometry::{Bistatic, GeometryFlag};
use crate::depth::matched_filter::PaperPlan;
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::parametric::{fit, Model};
use crate::depth::reference::ReferenceCurve;
use crate::depth::{Offset, PixelEstimate};
use pptof_base::geometry::Vec3;
use pptof_base::rng::Rng;
use pptof_base::units::SPEED_OF_LIGHT;
use std::path::Path;

/// Columns of `stability.csv`.
pub const COLUMNS: [&str; 7] = [
    "case",
    "estimator",
    "result",
    "within_3_crlb",
    "flagged",
    "reason",
    "ok",
];

fn row(
    csv: &mut Csv,
    case: &str,
    estimator: &str,
    result: String,
    within: bool,
    flag: Option<&str>,
) -> bool {
    let ok = within || flag.is_some();
    csv.push(vec![
        case.into(),
        estimator.into(),
        result,
        within.to_string(),
        flag.is_some().to_string(),
        flag.unwrap_or("").into(),
        ok.to_string(),
    ]);
    ok
}

/// Judge one estimate against the truth.
fn judge(
    csv: &mut Csv,
    case: &str,
    estimator: &str,
    est: &PixelEstimate,
    truth_m: Option<f64>,
    bound_m: Option<f64>,
) -> bool {
    let flag = (!est.validity.is_valid()).then(|| est.validity.reason());
    let finite = est.path_m.is_finite() && est.amplitude.is_finite() && est.offset.is_finite();
    let within = est.validity.is_valid()
        && finite
        && match (truth_m, bound_m.or(est.crlb_path_m)) {
            (Some(t), Some(b)) => (est.path_m - t).abs() <= 3.0 * b,
            _ => false,
        };
    row(
        csv,
        case,
        estimator,
        format!("path {} m, code {}", num(est.path_m), est.validity as u8),
        within,
        flag,
    )
}

/// Length: a flat list of stiff and extreme cases, each a few lines adding its row.
pub fn run(out: &Path, _size: Size, seed: u64) -> Result<String, OutputError> {
    let mut csv = Csv::new(&COLUMNS);
    let mut all_ok = true;
    // LED time constants from 1 ps to 1 ms against a 1 ns step: the step response is exact.
    for tau in [1e-12, 1e-9, 1e-6, 1e-3] {
        let led = hw_sim::led::Led::new(tau);
        let y = led.filter(&vec![1.0; 1000], 1e-9, 0.0);
        let err = y
            .iter()
            .enumerate()
            .map(|(n, v)| (v - (-(-((n + 1) as f64) * 1e-9 / tau).exp_m1())).abs())
            .fold(0.0, f64::max);
        let ok = err < 1e-12 && y.iter().all(|v| v.is_finite());
        all_ok &= row(
            &mut csv,
            &format!("LED tau {tau:e} s, step 1 ns"),
            "forward model",
            format!("max step-response error {err:e}"),
            ok,
            None,
        );
    }
    // RRC at beta = 0 and at its removable singularities.
    for beta in [0.0, 0.25, 1.0] {
        let at0 = hw_sim::rrc::rrc(0.0, 1.0, beta);
        let (edge, limit) = if beta > 0.0 {
            (
                hw_sim::rrc::rrc(1.0 / (4.0 * beta), 1.0, beta),
                hw_sim::rrc::rrc_at_edge(beta),
            )
        } else {
            (hw_sim::rrc::rrc(0.5, 1.0, 0.0), 2.0 / std::f64::consts::PI)
        };
        let ok = at0 == hw_sim::rrc::rrc_at_zero(beta)
            && (edge - limit).abs() < 1e-12
            && edge.is_finite();
        all_ok &= row(
            &mut csv,
            &format!("RRC beta {beta} at t = 0 and t = T/(4 beta)"),
            "forward model",
            format!("g(0) {at0:.6}, edge {edge:.6}"),
            ok,
            None,
        );
    }
    // SNR -30 and 100 dB, window-edge peaks, saturated, dark and NaN pixels, per estimator.
    let (r, window) = Source::LiFiMax.model();
    let delays: Vec<f64> = (0..16).map(|i| i as f64 * window / 15.0).collect();
    let grid = ReferenceCurve::from_fn(-60e-9, 60e-9, 12_001, |x| r.eval(x)).expect("grid");
    let ml = MlPlan::new(&r, &delays, &MlParams::default()).expect("plan");
    let paper = PaperPlan::new(&grid, &delays, Offset::Free).expect("plan");
    let mut scratch = vec![0.0; ml.scratch_len()];
    let mut rng = Rng::new(seed);
    let tau = -r.peak_lag() + 0.5 * window;
    // (case, samples, true delay, noise sigma)
    type Case = (String, Vec<f64>, Option<f64>, Option<f64>);
    let cases: Vec<Case> = {
        let mut v = Vec::new();
        for snr in [-30.0, 100.0] {
            let (m, s) = measure(&r, &delays, tau, 100.0, 10.0, snr, &mut rng);
            v.push((format!("SNR {snr} dB"), m, Some(tau), Some(s)));
        }
        for (name, t) in [
            ("peak at the window's start", -r.peak_lag()),
            ("peak at the window's end", -r.peak_lag() + window),
        ] {
            let (m, s) = measure(&r, &delays, t, 100.0, 10.0, 60.0, &mut rng);
            v.push((name.to_string(), m, Some(t), Some(s)));
        }
        v.push(("dark pixel (all zeros)".into(), vec![0.0; 16], None, None));
        let mut nan = measure(&r, &delays, tau, 100.0, 10.0, 60.0, &mut rng).0;
        nan[5] = f64::NAN;
        v.push(("NaN sample".into(), nan, None, None));
        v.push((
            "saturated pixel (both taps clipped: A - B = 0)".into(),
            vec![0.0; 16],
            None,
            None,
        ));
        v
    };
    for (case, m, truth, sigma) in &cases {
        for (name, est) in [
            ("ml", ml.estimate(m, *sigma, &mut scratch)),
            ("paper", paper.estimate(m, *sigma)),
        ] {
            let bound = match (truth, sigma) {
                (Some(t), Some(s)) => crlb_path(&r, &delays, *t, 100.0, *s, Offset::Free),
                _ => None,
            };
            all_ok &= judge(
                &mut csv,
                case,
                name,
                &est,
                truth.map(|t| t * SPEED_OF_LIGHT),
                bound.map(|b| {
                    b.max(if name == "paper" {
                        0.1 * SPEED_OF_LIGHT * 1e-9
                    } else {
                        0.0
                    })
                }),
            );
        }
    }
    // The geometry of eq. 22.
    let b = Bistatic {
        emitter: Vec3::new(0.05, 0.473, 0.563),
        camera: Vec3::new(0.07, 0.215, 0.60),
    };
    let d_er = (b.emitter - b.camera).norm();
    for (case, d, u) in [
        ("eq. 22: d < |E - R|", 0.5 * d_er, Vec3::new(0.0, 0.0, 1.0)),
        (
            "eq. 22: d = |E - R| (zero denominator along E - R)",
            d_er,
            (b.emitter - b.camera).unit().unwrap(),
        ),
        (
            "eq. 22: ray through the emitter",
            2.0,
            (b.emitter - b.camera).unit().unwrap(),
        ),
        ("eq. 22: NaN path", f64::NAN, Vec3::new(0.0, 0.0, 1.0)),
    ] {
        let (result, flag) = match b.range(d, u) {
            Ok(r) => (format!("d_RT {r}"), None),
            Err(f) => (
                format!("{f:?}"),
                Some(match f {
                    GeometryFlag::PathTooShort => "path too short",
                    GeometryFlag::ZeroDenominator => "zero denominator",
                    GeometryFlag::RayThroughEmitter => "ray through the emitter",
                    GeometryFlag::NotFinite => "not finite",
                }),
            ),
        };
        all_ok &= row(&mut csv, case, "geometry", result, false, flag);
    }
    // Sum of sines with near-equal frequencies: an ill-conditioned fit stays finite.
    let near = ReferenceCurve::from_fn(-1.0, 1.0, 401, |x| {
        (3.0 * x + 0.2).sin() + 0.5 * (3.0001 * x).sin()
    })
    .expect("curve");
    let f = fit(Model::Sines, &near, -1.0, 1.0);
    let ok = f.as_ref().is_some_and(|f| {
        f.r_squared.is_finite() && f.params.iter().all(|p| p.is_finite()) && f.r_squared > 0.999
    });
    all_ok &= row(
        &mut csv,
        "sum of sines, near-equal frequencies (3 and 3.0001)",
        "sines fit",
        f.map_or("no fit".into(), |f| format!("R^2 {:.6}", f.r_squared)),
        ok,
        None,
    );
    csv.write(&out.join("stability.csv"))?;
    let bad = csv.rows.iter().filter(|r| r[6] == "false").count();
    Ok(format!(
        "# stability: the extreme cases\n\n{} rows in `stability.csv`; {} neither within 3x the CRLB nor flagged{}.\n\n\
         Cases: LED tau 1 ps to 1 ms against a 1 ns step; the RRC at t = 0, t = T/(4 beta) and beta = 0; SNR -30 and \
         100 dB; peaks at the window's edges; dark, NaN and saturated pixels (the last as the estimator sees it: \
         both taps clipped make A - B = 0, and the tool flags it from A + B); the degenerate cases of eq. 22; a \
         sum of sines with near-equal frequencies. The paper estimator's bound includes its 0.1 ns grid-and-bias \
         floor on this 10 ps grid (docs/depth.md). The saturated flag itself is checked through the frame kernel \
         in tests/it/estimators.rs.\n",
        csv.rows.len(),
        bad,
        if all_ok { "" } else { " (a bug: see the rows with ok = false)" }
    ))
}
