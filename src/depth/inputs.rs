//! What a frame's estimate reads besides the estimator: the sweep's samples (single or
//! double precision planes) and each pixel's noise, or how to find it.

/// The noise standard deviation of each pixel's samples, in the sweep's units, or how to
/// find it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sigma<'a> {
    /// From each pixel's own fit residual (when M exceeds the unknowns).
    Residual,
    /// The same for every pixel.
    Constant(f64),
    /// One per pixel of the frame, row-major H x W (the sensor model's map,
    /// [`crate::depth::noise::SensorNoise::sigma_map`]).
    PerPixel(&'a [f64]),
}

/// A per-pixel sigma ([`Sigma::PerPixel`]) that says the pixel is not needed (the pixel
/// mask): it is not estimated and gets [`crate::depth::Validity::NotNeeded`]. Whole blocks of such
/// pixels cost no estimation time.
pub const NOT_NEEDED: f64 = f64::NEG_INFINITY;

impl Sigma<'_> {
    /// Pixel p's sigma, None for the residual.
    #[inline]
    pub fn at(&self, p: usize) -> Option<f64> {
        match *self {
            Sigma::Residual => None,
            Sigma::Constant(s) => Some(s),
            Sigma::PerPixel(v) => Some(v[p]),
        }
    }

    /// Pixels p..p + N's sigmas into `buf`, which is returned; None for the residual.
    #[inline]
    pub(super) fn lanes<'b, const N: usize>(
        &self,
        p: usize,
        buf: &'b mut [f64; N],
    ) -> Option<&'b mut [f64]> {
        match *self {
            Sigma::Residual => return None,
            Sigma::Constant(s) => buf.fill(s),
            Sigma::PerPixel(v) => buf.copy_from_slice(&v[p..p + N]),
        }
        Some(&mut buf[..])
    }
}

/// The input sweep: M planes of `pixels` values, f32 or f64.
#[derive(Debug, Clone, Copy)]
pub enum Samples<'a> {
    F32(&'a [f32]),
    F64(&'a [f64]),
}

impl Samples<'_> {
    pub(super) fn len(&self) -> usize {
        match self {
            Samples::F32(v) => v.len(),
            Samples::F64(v) => v.len(),
        }
    }
}
