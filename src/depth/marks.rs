//! Marks made on a frame after its estimate: the light test's dark pixels, and the outputs
//! of pixels a later test made invalid.

use super::estimate::Validity;

/// Mark the pixels the light test found dark (an infinite sigma from
/// [`crate::depth::noise::SensorNoise::light_map`]) [`Validity::NoLight`]: no detection
/// passed them, so they are "no signal" until told why.
pub fn mark_no_light(sigma: &[f64], validity: &mut [u8]) {
    for (v, s) in validity.iter_mut().zip(sigma) {
        if *s == f64::INFINITY {
            *v = Validity::NoLight as u8;
        }
    }
}

/// NaN path and bound where `validity` is not valid, as after the light tests' marks.
pub fn clear_invalid(validity: &[u8], path_m: &mut [f64], crlb_m: &mut [f64]) {
    for ((v, p), c) in validity.iter().zip(path_m).zip(crlb_m) {
        if *v != Validity::Valid as u8 {
            (*p, *c) = (f64::NAN, f64::NAN);
        }
    }
}
