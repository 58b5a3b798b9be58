//! The bistatic geometry: from a total path to a 3-D point (paper eqs. 20-22, appendix I).
//!
//! The total path d (with the offset d_o removed) defines an ellipsoid with foci at the
//! emitter E and the camera R: |E - T| + |T - R| = d (eq. 21). The target lies on the
//! pixel's ray T = R + u d_RT (eq. 20), and substituting gives (eq. 22, appendix I)
//!
//! d_RT = (d_ER^2 - d^2) / (2 (C . u - d)),   C = E - R,  d_ER = |C|.
//!
//! (The paper prints d_ER for the squared distance; this is the squared one, as its
//! appendix derives.) The solution exists when d > d_ER: then C . u <= d_ER < d, the
//! denominator is negative and never zero, and d_RT > 0. d <= d_ER (no ellipsoid), a
//! ray pointing at the emitter, and non-finite input are flagged, never inf. With E = R it
//! is d / 2.

use pptof_base::geometry::Vec3;

/// Why a path could not be placed on a ray.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GeometryFlag {
    /// d <= |E - R|: shorter than the direct emitter-to-camera distance.
    PathTooShort,
    /// The denominator of eq. 22 vanished (only possible when d <= |E - R|).
    ZeroDenominator,
    /// The ray passes through the emitter: the target would sit behind the lamp.
    RayThroughEmitter,
    /// A non-finite path or direction.
    NotFinite,
}

/// Emitter and camera positions, metres.
///
/// ```
/// use pptof_base::geometry::Vec3;
/// use pptof::depth::geometry::Bistatic;
///
/// // The paper's bench: E = (5, 47.3, 56.3) cm, R = (7, 21.5, 60) cm, a target 25 cm ahead.
/// let b = Bistatic { emitter: Vec3::new(0.05, 0.473, 0.563), camera: Vec3::new(0.07, 0.215, 0.60) };
/// let t = Vec3::new(0.07, 0.215, 0.85);
/// let d = (b.emitter - t).norm() + (t - b.camera).norm();
/// let u = Vec3::new(0.0, 0.0, 1.0);
/// assert!((b.range(d, u).unwrap() - 0.25).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bistatic {
    pub emitter: Vec3,
    pub camera: Vec3,
}

/// Relative tolerance for "the ray points at the emitter".
const PARALLEL_TOLERANCE: f64 = 1e-9;

/// What eq. 22 needs of one ray, computed once per pixel: a frame places the same rays
/// sweep after sweep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayTerms {
    /// C . u, m.
    cu: f64,
    /// Set when nothing can be placed on the ray whatever the path: u not finite, or u
    /// pointing at the emitter.
    flag: Option<GeometryFlag>,
}

/// |E - R|^2 and |E - R|, m^2 and m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Baseline {
    d_er2: f64,
    d_er: f64,
}

impl Bistatic {
    /// The receiver-to-target distance d_RT for path `d` (offset removed) along unit `u`.
    pub fn range(&self, d: f64, u: Vec3) -> Result<f64, GeometryFlag> {
        self.range_on(d, self.ray_terms(u), self.baseline())
    }

    /// The emitter-camera distance terms of eq. 22.
    pub fn baseline(&self) -> Baseline {
        let c = self.emitter - self.camera;
        let d_er2 = c.dot(c);
        Baseline {
            d_er2,
            d_er: d_er2.sqrt(),
        }
    }

    /// The per-ray terms of eq. 22 for unit `u`.
    pub fn ray_terms(&self, u: Vec3) -> RayTerms {
        if !u.is_finite() {
            return RayTerms {
                cu: 0.0,
                flag: Some(GeometryFlag::NotFinite),
            };
        }
        let c = self.emitter - self.camera;
        let d_er = self.baseline().d_er;
        let cu = c.dot(u);
        let at_emitter = d_er > 0.0 && c.cross(u).norm() <= PARALLEL_TOLERANCE * d_er && cu > 0.0;
        RayTerms {
            cu,
            flag: at_emitter.then_some(GeometryFlag::RayThroughEmitter),
        }
    }

    /// d_RT for path `d` (offset removed) on a ray given by its terms: [`Bistatic::range`]
    /// with the per-ray and per-bench work done beforehand.
    #[inline]
    pub fn range_on(&self, d: f64, ray: RayTerms, base: Baseline) -> Result<f64, GeometryFlag> {
        if !d.is_finite() || ray.flag == Some(GeometryFlag::NotFinite) {
            return Err(GeometryFlag::NotFinite);
        }
        let Baseline { d_er2, d_er } = base;
        if d <= d_er {
            return Err(GeometryFlag::PathTooShort);
        }
        if let Some(f) = ray.flag {
            return Err(f);
        }
        let cu = ray.cu;
        let den = 2.0 * (cu - d);
        if den == 0.0 {
            return Err(GeometryFlag::ZeroDenominator);
        }
        let r = (d_er2 - d * d) / den;
        if r.is_finite() && r > 0.0 {
            Ok(r)
        } else {
            Err(GeometryFlag::NotFinite)
        }
    }

    /// The target point T = R + u d_RT (eq. 20).
    pub fn point(&self, d: f64, u: Vec3) -> Result<Vec3, GeometryFlag> {
        self.range(d, u).map(|r| self.camera + u * r)
    }
}

/// Pinhole intrinsics and pose of the camera, for per-pixel observation vectors.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelRays {
    pub width: usize,
    pub height: usize,
    /// Focal length over pixel pitch, pixels (f / p_x, f / p_y).
    pub focal_px: (f64, f64),
    /// Principal point in pixel-edge coordinates (pixel (c, r) has its centre at c + 0.5).
    pub principal: (f64, f64),
    /// Camera axes in world coordinates: right, down, forward.
    pub axes: [Vec3; 3],
}

impl PixelRays {
    /// The unit observation vector u_R of pixel (col, row), world coordinates.
    pub fn direction(&self, col: usize, row: usize) -> Vec3 {
        let x = (col as f64 + 0.5 - self.principal.0) / self.focal_px.0;
        let y = (row as f64 + 0.5 - self.principal.1) / self.focal_px.1;
        let n = (x * x + y * y + 1.0).sqrt();
        (self.axes[0] * x + self.axes[1] * y + self.axes[2]) * (1.0 / n)
    }

    /// z-depth of a point in the camera frame relative to `camera`.
    pub fn depth(&self, camera: Vec3, p: Vec3) -> f64 {
        (p - camera).dot(self.axes[2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pptof_base::rng::Rng;

    /// The slow twin: bisection of f(t) = |R + u t - E| + t - d on [0, d].
    fn direct(b: &Bistatic, d: f64, u: Vec3) -> f64 {
        let f = |t: f64| (b.camera + u * t - b.emitter).norm() + t - d;
        let (mut lo, mut hi) = (0.0, d);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if f(mid) > 0.0 {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        0.5 * (lo + hi)
    }

    #[test]
    fn random_bistatic_configurations_agree_with_a_direct_ray_ellipsoid_solve() {
        let mut rng = Rng::new(21);
        let mut v = || {
            Vec3::new(
                rng.uniform() - 0.5,
                rng.uniform() - 0.5,
                rng.uniform() - 0.5,
            )
        };
        for _ in 0..2000 {
            let b = Bistatic {
                emitter: v() * 2.0,
                camera: v() * 2.0,
            };
            let u = v().unit().unwrap();
            let d_er = (b.emitter - b.camera).norm();
            let d = d_er + 0.01 + 3.0 * v().x.abs();
            let r = b.range(d, u).unwrap();
            let slow = direct(&b, d, u);
            assert!((r - slow).abs() < 1e-9 * d, "{r} vs {slow}");
            let t = b.point(d, u).unwrap();
            let path = (b.emitter - t).norm() + (t - b.camera).norm();
            assert!((path - d).abs() < 1e-12 * d);
        }
    }

    #[test]
    fn colocated_emitter_and_camera_give_half_the_path() {
        let p = Vec3::new(0.1, 0.2, 0.3);
        let b = Bistatic {
            emitter: p,
            camera: p,
        };
        let u = Vec3::new(0.0, 0.6, 0.8);
        assert!((b.range(1.7, u).unwrap() - 0.85).abs() < 1e-15);
    }

    #[test]
    fn degenerate_cases_are_flagged_never_inf() {
        let b = Bistatic {
            emitter: Vec3::new(0.0, 0.3, 0.0),
            camera: Vec3::new(0.0, 0.0, 0.0),
        };
        let u = Vec3::new(0.0, 0.0, 1.0);
        assert_eq!(b.range(0.3, u), Err(GeometryFlag::PathTooShort));
        assert_eq!(b.range(0.1, u), Err(GeometryFlag::PathTooShort));
        assert_eq!(b.range(-1.0, u), Err(GeometryFlag::PathTooShort));
        assert_eq!(b.range(f64::NAN, u), Err(GeometryFlag::NotFinite));
        assert_eq!(b.range(f64::INFINITY, u), Err(GeometryFlag::NotFinite));
        assert_eq!(
            b.range(1.0, Vec3::new(f64::NAN, 0.0, 1.0)),
            Err(GeometryFlag::NotFinite)
        );
        assert_eq!(
            b.range(1.0, Vec3::new(0.0, 1.0, 0.0)),
            Err(GeometryFlag::RayThroughEmitter)
        );
        // Pointing straight away from the emitter is fine: the target is behind the camera's
        // back of the ellipsoid, (d - d_ER) / 2 away.
        assert!((b.range(1.0, Vec3::new(0.0, -1.0, 0.0)).unwrap() - 0.35).abs() < 1e-15);
        // Just above d_ER the target is close to the camera, finite.
        let r = b.range(0.3 + 1e-12, u).unwrap();
        assert!(r.is_finite() && r > 0.0 && r < 1e-9);
    }
}
