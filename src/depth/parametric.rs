//! Parametric models of the correlation curve (paper eqs. 24-26, n = 2), fitted by
//! Levenberg–Marquardt, and used as the reference for depth retrieval (Fig. 10).
//!
//! - Gaussian (24): y = sum_i a_i exp(-((t - b_i) / c_i)^2)
//! - sum of sines (25): y = sum_i a_i sin(b_i t + c_i)
//! - Fourier (26): y = a_0 + sum_i a_i cos(i w t) + b_i sin(i w t)
//!
//! Time is fitted in normalised units x = (t - t_c) / t_s over the fit window (centre
//! t_c, half-width t_s) so every parameter is of order one; [`Fit::eval`] takes seconds.
//! Each model is started from several initial guesses and the best fit (largest R^2) kept.

use super::reference::{ReferenceCurve, ReferenceError};
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{storage::Owned, DMatrix, DVector, Dyn};

/// Which parametric model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model {
    Gaussian,
    Sines,
    Fourier,
}

impl Model {
    pub fn name(self) -> &'static str {
        match self {
            Model::Gaussian => "gaussian",
            Model::Sines => "sines",
            Model::Fourier => "fourier",
        }
    }

    /// The model at normalised time x with parameters p (6 of them for n = 2).
    pub fn value(self, p: &[f64], x: f64) -> f64 {
        match self {
            Model::Gaussian => (0..2)
                .map(|i| {
                    let (a, b, c) = (p[3 * i], p[3 * i + 1], p[3 * i + 2]);
                    a * (-((x - b) / c).powi(2)).exp()
                })
                .sum(),
            Model::Sines => (0..2)
                .map(|i| p[3 * i] * (p[3 * i + 1] * x + p[3 * i + 2]).sin())
                .sum(),
            Model::Fourier => {
                let w = p[5];
                p[0] + p[1] * (w * x).cos()
                    + p[2] * (w * x).sin()
                    + p[3] * (2.0 * w * x).cos()
                    + p[4] * (2.0 * w * x).sin()
            }
        }
    }

    /// d value / d p_k at x, written into `g` (6 entries).
    pub fn gradient(self, p: &[f64], x: f64, g: &mut [f64]) {
        match self {
            Model::Gaussian => {
                for i in 0..2 {
                    let (a, b, c) = (p[3 * i], p[3 * i + 1], p[3 * i + 2]);
                    let z = (x - b) / c;
                    let e = (-z * z).exp();
                    g[3 * i] = e;
                    g[3 * i + 1] = a * e * 2.0 * z / c;
                    g[3 * i + 2] = a * e * 2.0 * z * z / c;
                }
            }
            Model::Sines => {
                for i in 0..2 {
                    let (a, b, c) = (p[3 * i], p[3 * i + 1], p[3 * i + 2]);
                    let ph = b * x + c;
                    g[3 * i] = ph.sin();
                    g[3 * i + 1] = a * x * ph.cos();
                    g[3 * i + 2] = a * ph.cos();
                }
            }
            Model::Fourier => {
                let w = p[5];
                let (c1, s1, c2, s2) = (
                    (w * x).cos(),
                    (w * x).sin(),
                    (2.0 * w * x).cos(),
                    (2.0 * w * x).sin(),
                );
                g[0] = 1.0;
                g[1] = c1;
                g[2] = s1;
                g[3] = c2;
                g[4] = s2;
                g[5] = x * (-p[1] * s1 + p[2] * c1) + 2.0 * x * (-p[3] * s2 + p[4] * c2);
            }
        }
    }
}

/// The least-squares problem of one model on (x, y) samples.
#[derive(Debug, Clone)]
pub struct FitProblem {
    pub model: Model,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub p: DVector<f64>,
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for FitProblem {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, p: &DVector<f64>) {
        self.p.copy_from(p);
    }

    fn params(&self) -> DVector<f64> {
        self.p.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let p = self.p.as_slice();
        let r = DVector::from_iterator(
            self.x.len(),
            self.x
                .iter()
                .zip(&self.y)
                .map(|(&x, &y)| self.model.value(p, x) - y),
        );
        r.iter().all(|v| v.is_finite()).then_some(r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let p = self.p.as_slice();
        let mut j = DMatrix::zeros(self.x.len(), 6);
        let mut g = [0.0; 6];
        for (row, &x) in self.x.iter().enumerate() {
            self.model.gradient(p, x, &mut g);
            for k in 0..6 {
                j[(row, k)] = g[k];
            }
        }
        j.iter().all(|v| v.is_finite()).then_some(j)
    }
}

/// A fitted model.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    pub model: Model,
    /// Parameters in normalised time (see the module documentation).
    pub params: Vec<f64>,
    /// Centre and half-width of the fit window, seconds.
    pub centre: f64,
    pub half_width: f64,
    /// Coefficient of determination on the fitted samples.
    pub r_squared: f64,
    /// Whether Levenberg–Marquardt reported success.
    pub converged: bool,
}

impl Fit {
    /// The model at lag `t` seconds.
    pub fn eval(&self, t: f64) -> f64 {
        self.model
            .value(&self.params, (t - self.centre) / self.half_width)
    }

    /// The fitted model as a reference curve over its window, `n` samples.
    pub fn reference(&self, n: usize) -> Result<ReferenceCurve, ReferenceError> {
        ReferenceCurve::from_fn(
            self.centre - self.half_width,
            self.centre + self.half_width,
            n,
            |t| self.eval(t),
        )
    }
}

/// Initial guesses for `model` on normalised samples.
fn starts(model: Model, x: &[f64], y: &[f64]) -> Vec<Vec<f64>> {
    let (imax, &ymax) = y
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .unwrap();
    let ymin = y.iter().copied().fold(f64::INFINITY, f64::min);
    let xp = x[imax];
    // Half width at half maximum above the minimum, in normalised units.
    let half = 0.5 * (ymax + ymin);
    let left = (0..imax)
        .rev()
        .find(|&k| y[k] < half)
        .map_or(x[0], |k| x[k]);
    let right = (imax..y.len())
        .find(|&k| y[k] < half)
        .map_or(x[x.len() - 1], |k| x[k]);
    let hw = (0.5 * (right - left)).max(1e-3);
    match model {
        Model::Gaussian => {
            let c = hw / (2f64.ln()).sqrt();
            vec![
                vec![ymax - ymin, xp, c, ymin, xp, 10.0],
                vec![0.7 * ymax, xp, 0.7 * c, 0.3 * ymax, xp, 2.0 * c],
                vec![ymax, xp, c, -0.2 * ymax.abs(), xp, 3.0 * c],
                vec![ymax, xp - 0.3 * c, c, 0.5 * ymax, xp + 0.3 * c, c],
            ]
        }
        Model::Sines => {
            // A bump of half width hw is the top of a sine of frequency pi / (2 hw).
            let mut out = Vec::new();
            for k in [0.5, 1.0, 1.5] {
                let b = k * std::f64::consts::FRAC_PI_2 / hw;
                let amp = 0.5 * (ymax - ymin);
                out.push(vec![
                    amp,
                    b,
                    std::f64::consts::FRAC_PI_2 - b * xp,
                    0.5 * (ymax + ymin),
                    1e-3,
                    std::f64::consts::FRAC_PI_2,
                ]);
                out.push(vec![
                    ymax,
                    b,
                    std::f64::consts::FRAC_PI_2 - b * xp,
                    0.1 * amp,
                    3.0 * b,
                    0.0,
                ]);
            }
            out
        }
        Model::Fourier => [0.5, 1.0, 1.5, 2.0, 3.0]
            .iter()
            .map(|&k| {
                let w = k * std::f64::consts::FRAC_PI_2 / hw;
                linear_fourier(x, y, w)
            })
            .collect(),
    }
}

/// Fourier coefficients by linear least squares for a fixed w (normal equations).
fn linear_fourier(x: &[f64], y: &[f64], w: f64) -> Vec<f64> {
    let basis = |t: f64| {
        [
            1.0,
            (w * t).cos(),
            (w * t).sin(),
            (2.0 * w * t).cos(),
            (2.0 * w * t).sin(),
        ]
    };
    let mut a = DMatrix::<f64>::zeros(5, 5);
    let mut b = DVector::<f64>::zeros(5);
    for (&t, &v) in x.iter().zip(y) {
        let f = basis(t);
        for r in 0..5 {
            b[r] += f[r] * v;
            for c in 0..5 {
                a[(r, c)] += f[r] * f[c];
            }
        }
    }
    let sol = a.lu().solve(&b).unwrap_or_else(|| DVector::zeros(5));
    let mut p: Vec<f64> = sol.iter().copied().collect();
    p.push(w);
    p
}

/// Fit `model` to the reference samples with lags in [lo, hi] seconds.
///
/// ```
/// use pptof::depth::parametric::{fit, Model};
/// use pptof::depth::reference::ReferenceCurve;
///
/// let c = ReferenceCurve::from_fn(-50e-9, 50e-9, 1001, |x| (-(x / 20e-9).powi(2)).exp()).unwrap();
/// let f = fit(Model::Gaussian, &c, -40e-9, 40e-9).unwrap();
/// assert!(f.r_squared > 0.99999);
/// assert!((f.eval(7e-9) - c.eval(7e-9)).abs() < 1e-4);
/// ```
pub fn fit(model: Model, reference: &ReferenceCurve, lo: f64, hi: f64) -> Option<Fit> {
    let (x, y): (Vec<f64>, Vec<f64>) = reference
        .lags()
        .iter()
        .zip(reference.values())
        .filter(|(&t, _)| t >= lo && t <= hi)
        .map(|(&t, &v)| (t, v))
        .unzip();
    if x.len() < 8 {
        return None;
    }
    let centre = 0.5 * (lo + hi);
    let half_width = 0.5 * (hi - lo);
    let xn: Vec<f64> = x.iter().map(|&t| (t - centre) / half_width).collect();
    let mean = y.iter().sum::<f64>() / y.len() as f64;
    let ss_tot: f64 = y.iter().map(|v| (v - mean).powi(2)).sum();
    let mut best: Option<Fit> = None;
    for p0 in starts(model, &xn, &y) {
        let problem = FitProblem {
            model,
            x: xn.clone(),
            y: y.clone(),
            p: DVector::from_vec(p0),
        };
        let (solved, report) = LevenbergMarquardt::new()
            .with_patience(200)
            .minimize(problem);
        let Some(r) = solved.residuals() else {
            continue;
        };
        let ss_res: f64 = r.iter().map(|v| v * v).sum();
        let r2 = if ss_tot > 0.0 {
            1.0 - ss_res / ss_tot
        } else {
            0.0
        };
        if !r2.is_finite() {
            continue;
        }
        let candidate = Fit {
            model,
            params: solved.p.iter().copied().collect(),
            centre,
            half_width,
            r_squared: r2,
            converged: report.termination.was_successful(),
        };
        if best
            .as_ref()
            .is_none_or(|b| candidate.r_squared > b.r_squared)
        {
            best = Some(candidate);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use levenberg_marquardt::differentiate_numerically;

    #[test]
    fn jacobians_match_numerical_differentiation() {
        let x: Vec<f64> = (0..40).map(|i| -1.0 + i as f64 / 20.0).collect();
        let cases = [
            (Model::Gaussian, vec![0.9, 0.1, 0.4, -0.2, -0.3, 0.9]),
            (Model::Sines, vec![0.8, 1.3, 0.4, 0.2, 4.1, -0.7]),
            (Model::Fourier, vec![0.1, 0.5, -0.3, 0.2, 0.05, 2.2]),
        ];
        for (model, p) in cases {
            let y = vec![0.0; x.len()];
            let mut problem = FitProblem {
                model,
                x: x.clone(),
                y,
                p: DVector::from_vec(p),
            };
            let numeric = differentiate_numerically(&mut problem).unwrap();
            let analytic = problem.jacobian().unwrap();
            let err = (&numeric - &analytic).abs().max();
            assert!(err < 1e-6, "{}: max Jacobian error {err}", model.name());
        }
    }

    #[test]
    fn recovers_its_own_curves() {
        for (model, p) in [
            (Model::Gaussian, vec![0.8, 0.05, 0.3, 0.2, -0.1, 0.9]),
            (Model::Fourier, vec![0.1, 0.5, -0.3, 0.2, 0.05, 2.0]),
        ] {
            let r = ReferenceCurve::from_fn(-1.0, 1.0, 401, |t| model.value(&p, t)).unwrap();
            let f = fit(model, &r, -1.0, 1.0).unwrap();
            assert!(
                f.r_squared > 1.0 - 1e-10,
                "{}: R^2 {}",
                model.name(),
                f.r_squared
            );
            assert!((f.eval(0.37) - model.value(&p, 0.37)).abs() < 1e-6);
        }
    }
}
