//! The reference correlation curve C(x) the estimators match against.
//!
//! C comes as samples (lag in seconds, value), from the forward model (`pptof reference`,
//! `reference.npy`), from a calibration sweep ([`crate::depth::calibration`]) or from a
//! fitted parametric model. Between samples it is a natural cubic spline: C^2, with an
//! analytic first and second derivative, so estimators can refine delays continuously off
//! the sample grid. Outside the sampled lags C is not known: [`ReferenceCurve::domain`]
//! says where it is, and estimators keep every s_i - tau inside it.

/// Why samples do not make a reference curve.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ReferenceError {
    #[error("the reference has {0} samples; at least 4 are needed")]
    TooFew(usize),
    #[error("reference row {row}: lag {lag} s or value {value} is not finite")]
    NotFinite { row: usize, lag: f64, value: f64 },
    #[error("reference row {row}: lag {lag} s does not increase (previous {previous} s); lags must be strictly increasing")]
    NotIncreasing { row: usize, lag: f64, previous: f64 },
    #[error("the reference is flat (every value {0}); it carries no delay information")]
    Flat(f64),
}

/// A natural cubic spline through (lag, C) samples.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceCurve {
    x: Vec<f64>,
    y: Vec<f64>,
    /// Second derivatives at the knots.
    m: Vec<f64>,
    /// Uniform knot spacing, if the lags are uniform (fast look-up).
    uniform: Option<f64>,
}

impl ReferenceCurve {
    /// A curve through `lags` (seconds, strictly increasing) and `values`.
    pub fn new(lags: Vec<f64>, values: Vec<f64>) -> Result<ReferenceCurve, ReferenceError> {
        assert_eq!(lags.len(), values.len());
        let n = lags.len();
        if n < 4 {
            return Err(ReferenceError::TooFew(n));
        }
        for (row, (&lag, &value)) in lags.iter().zip(&values).enumerate() {
            if !lag.is_finite() || !value.is_finite() {
                return Err(ReferenceError::NotFinite { row, lag, value });
            }
            if row > 0 && lag <= lags[row - 1] {
                return Err(ReferenceError::NotIncreasing {
                    row,
                    lag,
                    previous: lags[row - 1],
                });
            }
        }
        if values.iter().all(|&v| v == values[0]) {
            return Err(ReferenceError::Flat(values[0]));
        }
        let m = natural_spline_second_derivatives(&lags, &values);
        let h0 = (lags[n - 1] - lags[0]) / (n - 1) as f64;
        let uniform = lags
            .windows(2)
            .all(|w| ((w[1] - w[0]) - h0).abs() <= 1e-9 * h0)
            .then_some(h0);
        Ok(ReferenceCurve {
            x: lags,
            y: values,
            m,
            uniform,
        })
    }

    /// A curve from N x 2 row-major data (lag, value), as in `reference.npy`.
    pub fn from_rows(rows: &[f64]) -> Result<ReferenceCurve, ReferenceError> {
        let lags = rows.chunks(2).map(|r| r[0]).collect();
        let values = rows.chunks(2).map(|r| r[1]).collect();
        ReferenceCurve::new(lags, values)
    }

    /// A curve sampling `f` on `n` uniform lags over [lo, hi].
    pub fn from_fn(
        lo: f64,
        hi: f64,
        n: usize,
        f: impl Fn(f64) -> f64,
    ) -> Result<ReferenceCurve, ReferenceError> {
        let h = (hi - lo) / (n.max(2) - 1) as f64;
        let lags: Vec<f64> = (0..n).map(|i| lo + i as f64 * h).collect();
        let values = lags.iter().map(|&x| f(x)).collect();
        ReferenceCurve::new(lags, values)
    }

    /// The lags where C is known, seconds.
    pub fn domain(&self) -> (f64, f64) {
        (self.x[0], self.x[self.x.len() - 1])
    }

    /// The sample lags, seconds.
    pub fn lags(&self) -> &[f64] {
        &self.x
    }

    /// The sample values.
    pub fn values(&self) -> &[f64] {
        &self.y
    }

    /// The smallest spacing between sample lags, seconds.
    pub fn min_spacing(&self) -> f64 {
        self.x
            .windows(2)
            .map(|w| w[1] - w[0])
            .fold(f64::INFINITY, f64::min)
    }

    /// Lag of the largest sample, seconds.
    pub fn peak_lag(&self) -> f64 {
        let i = self
            .y
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i);
        self.x[i]
    }

    /// Full width at half maximum of the lobe around the largest sample, seconds (the
    /// whole domain if the lobe runs off an end).
    pub fn main_lobe_width(&self) -> f64 {
        let i = self
            .y
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i);
        let half = 0.5 * self.y[i];
        let left = (0..i)
            .rev()
            .find(|&k| self.y[k] < half)
            .map_or(self.x[0], |k| self.x[k]);
        let right = (i + 1..self.y.len())
            .find(|&k| self.y[k] < half)
            .map_or(self.x[self.x.len() - 1], |k| self.x[k]);
        right - left
    }

    /// The knot interval holding `x` (clamped to the domain).
    #[inline]
    fn interval(&self, x: f64) -> usize {
        let n = self.x.len();
        let k = match self.uniform {
            Some(h) => {
                let p = (x - self.x[0]) / h;
                if p.is_nan() || p <= 0.0 {
                    0
                } else {
                    p as usize
                }
            }
            None => self.x.partition_point(|&v| v <= x).saturating_sub(1),
        };
        k.min(n - 2)
    }

    /// C(x), C'(x) and C''(x); outside the domain the end value is held (derivatives 0).
    #[inline]
    pub fn eval3(&self, x: f64) -> (f64, f64, f64) {
        let (lo, hi) = self.domain();
        if x.is_nan() || x < lo {
            return (self.y[0], 0.0, 0.0);
        }
        if x > hi {
            return (self.y[self.y.len() - 1], 0.0, 0.0);
        }
        let k = self.interval(x);
        let (x0, x1) = (self.x[k], self.x[k + 1]);
        let h = x1 - x0;
        let a = (x1 - x) / h;
        let b = (x - x0) / h;
        let (m0, m1) = (self.m[k], self.m[k + 1]);
        let (y0, y1) = (self.y[k], self.y[k + 1]);
        let v = a * y0 + b * y1 + ((a * a * a - a) * m0 + (b * b * b - b) * m1) * h * h / 6.0;
        let d = (y1 - y0) / h + ((1.0 - 3.0 * a * a) * m0 + (3.0 * b * b - 1.0) * m1) * h / 6.0;
        let dd = a * m0 + b * m1;
        (v, d, dd)
    }

    /// C(x).
    #[inline]
    pub fn eval(&self, x: f64) -> f64 {
        self.eval3(x).0
    }

    /// C(x) and C'(x).
    #[inline]
    pub fn eval2(&self, x: f64) -> (f64, f64) {
        let (v, d, _) = self.eval3(x);
        (v, d)
    }
}

/// Second derivatives of the natural cubic spline through (x, y) (Thomas algorithm).
fn natural_spline_second_derivatives(x: &[f64], y: &[f64]) -> Vec<f64> {
    let n = x.len();
    let mut m = vec![0.0; n];
    let mut c = vec![0.0; n];
    let mut d = vec![0.0; n];
    for i in 1..n - 1 {
        let h0 = x[i] - x[i - 1];
        let h1 = x[i + 1] - x[i];
        let a = h0 / 6.0;
        let b = (h0 + h1) / 3.0;
        let cc = h1 / 6.0;
        let rhs = (y[i + 1] - y[i]) / h1 - (y[i] - y[i - 1]) / h0;
        let denom = b - a * c[i - 1];
        c[i] = cc / denom;
        d[i] = (rhs - a * d[i - 1]) / denom;
    }
    for i in (1..n - 1).rev() {
        m[i] = d[i] - c[i] * m[i + 1];
    }
    m
}

/// A lag grid: first lag (s), step (s), number of lags.
pub type LagGrid = (f64, f64, usize);

/// Most rows [`default_lag_grid`] gives.
const DEFAULT_MAX_ROWS: f64 = 20_000.0;

/// The lag grid centred on zero lag over `window_s` (full width, s) in steps of `step_s`.
pub fn centred_lag_grid(window_s: f64, step_s: f64) -> LagGrid {
    let half = (0.5 * window_s / step_s).floor() as usize;
    (-(half as f64) * step_s, step_s, 2 * half + 1)
}

/// The reference's default lag grid over `window_s`: the delayer's 10 ps step, made coarser
/// in 10 ps steps where that keeps the curve to at most 20 001 rows.
pub fn default_lag_grid(window_s: f64) -> LagGrid {
    let step = ((window_s / DEFAULT_MAX_ROWS / 10e-12).ceil().max(1.0)) * 10e-12;
    centred_lag_grid(window_s, step)
}

/// Rows of (lag s, C) of a correlation tabulated on a lag grid (`values[i]` at lag
/// `grid.0 + i grid.1`), flattened: the layout of `reference.npy` and of
/// [`ReferenceCurve::from_rows`].
pub fn correlation_rows(values: &[f64], grid: LagGrid) -> Vec<f64> {
    debug_assert_eq!(values.len(), grid.2);
    values
        .iter()
        .enumerate()
        .flat_map(|(i, &v)| [grid.0 + i as f64 * grid.1, v])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_smooth_curves_with_accurate_derivatives() {
        let f = |x: f64| (-(x / 40e-9).powi(2)).exp();
        let c = ReferenceCurve::from_fn(-200e-9, 200e-9, 4001, f).unwrap();
        for x in [-73.3e-9, 0.0, 12.345e-9, 150e-9] {
            let (v, d, dd) = c.eval3(x);
            let s = 40e-9f64;
            let fd = -2.0 * x / (s * s) * f(x);
            let fdd = (4.0 * x * x / s.powi(4) - 2.0 / (s * s)) * f(x);
            assert!((v - f(x)).abs() < 1e-9, "{x}");
            assert!((d - fd).abs() < 1e-5 * 2.0 / s, "{x}: {d} vs {fd}");
            assert!(
                (dd - fdd).abs() < 1e-3 * 2.0 / (s * s),
                "{x}: {dd} vs {fdd}"
            );
        }
    }

    #[test]
    fn derivative_matches_finite_differences_on_nonuniform_knots() {
        let lags: Vec<f64> = (0..50).map(|i| (i as f64).powf(1.3) * 1e-9).collect();
        let values: Vec<f64> = lags.iter().map(|&x| (x * 1e8).sin()).collect();
        let c = ReferenceCurve::new(lags, values).unwrap();
        assert!(c.uniform.is_none());
        for x in [3.3e-9, 17.7e-9, 55.5e-9] {
            let h = 1e-15;
            let fd = (c.eval(x + h) - c.eval(x - h)) / (2.0 * h);
            let (_, d, dd) = c.eval3(x);
            assert!((d - fd).abs() < 1e-6 * d.abs().max(1e8), "{d} vs {fd}");
            let fdd = (c.eval2(x + 1e-13).1 - c.eval2(x - 1e-13).1) / 2e-13;
            assert!(
                (dd - fdd).abs() < 1e-4 * dd.abs().max(1e16),
                "{dd} vs {fdd}"
            );
        }
    }

    #[test]
    fn passes_through_its_samples_and_holds_ends() {
        let c = ReferenceCurve::new(vec![0.0, 1.0, 2.0, 4.0], vec![0.0, 1.0, 0.5, -1.0]).unwrap();
        for (x, y) in [(0.0, 0.0), (1.0, 1.0), (2.0, 0.5), (4.0, -1.0)] {
            assert!((c.eval(x) - y).abs() < 1e-12);
        }
        assert_eq!(c.eval3(-1.0), (0.0, 0.0, 0.0));
        assert_eq!(c.eval3(9.0), (-1.0, 0.0, 0.0));
        assert_eq!(c.eval3(f64::NAN), (0.0, 0.0, 0.0));
    }

    #[test]
    fn malformed_samples_are_named_errors() {
        assert_eq!(
            ReferenceCurve::new(vec![0.0; 3], vec![0.0; 3]),
            Err(ReferenceError::TooFew(3))
        );
        let e =
            ReferenceCurve::new(vec![0.0, 1.0, 1.0, 2.0], vec![0.0, 1.0, 2.0, 3.0]).unwrap_err();
        assert!(e.to_string().contains("row 2") && e.to_string().contains("strictly increasing"));
        let e = ReferenceCurve::new(vec![0.0, 1.0, 2.0, 3.0], vec![0.0, f64::NAN, 2.0, 3.0])
            .unwrap_err();
        assert!(matches!(e, ReferenceError::NotFinite { row: 1, .. }));
        assert!(matches!(
            ReferenceCurve::new(vec![0.0, 1.0, 2.0, 3.0], vec![0.5; 4]),
            Err(ReferenceError::Flat(_))
        ));
    }
}
