//! A camera's lens as its maker calibrated it (pmd Royale's `get_lens_parameters`): focal
//! lengths and principal point in pixels, and the plumb-bob distortion (radial k1, k2, k3;
//! tangential p1, p2). It replaces the scene file's pinhole where a camera reports one:
//! each pixel's observation vector u_R (eqs. 20-22) is its undistorted ray, computed once
//! per placement.

use serde::{Deserialize, Serialize};

/// The lens, pixel coordinates counted from the centre of the top-left pixel (ROS's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lens {
    /// (fx, fy), pixels.
    pub focal_px: (f64, f64),
    /// (cx, cy), pixels.
    pub centre_px: (f64, f64),
    /// Radial terms k1, k2, k3 (missing ones are 0).
    pub radial: [f64; 3],
    /// Tangential terms p1, p2.
    pub tangential: (f64, f64),
}

/// Fixed-point steps of the undistortion; a lens whose distortion this does not undo to
/// 1e-12 in normalised coordinates within them keeps the last step.
const STEPS: usize = 50;

impl Lens {
    /// Whether any distortion term is non-zero.
    pub fn distorted(&self) -> bool {
        self.radial.iter().any(|&k| k != 0.0) || self.tangential != (0.0, 0.0)
    }

    /// The plumb-bob distortion of normalised coordinates (x, y).
    pub fn distort(&self, (x, y): (f64, f64)) -> (f64, f64) {
        let [k1, k2, k3] = self.radial;
        let (p1, p2) = self.tangential;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// The normalised, undistorted coordinates of pixel (col, row): the inverse of
    /// [`Lens::distort`] by fixed-point iteration from the distorted point.
    pub fn undistort(&self, col: f64, row: f64) -> (f64, f64) {
        let xd = (col - self.centre_px.0) / self.focal_px.0;
        let yd = (row - self.centre_px.1) / self.focal_px.1;
        if !self.distorted() {
            return (xd, yd);
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..STEPS {
            let (dx, dy) = self.distort((x, y));
            let (nx, ny) = (x + (xd - dx), y + (yd - dy));
            let done = (nx - x).abs().max((ny - y).abs()) < 1e-12;
            (x, y) = (nx, ny);
            if done || !(x.is_finite() && y.is_finite()) {
                break;
            }
        }
        (x, y)
    }

    /// camera_info's plumb-bob coefficients: k1, k2, p1, p2, k3.
    pub fn plumb_bob(&self) -> [f64; 5] {
        let [k1, k2, k3] = self.radial;
        [k1, k2, self.tangential.0, self.tangential.1, k3]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lens(radial: [f64; 3], tangential: (f64, f64)) -> Lens {
        Lens {
            focal_px: (600.0, 610.0),
            centre_px: (319.5, 119.5),
            radial,
            tangential,
        }
    }

    #[test]
    fn undistortion_inverts_the_distortion_across_the_image() {
        let l = lens([-0.25, 0.08, -0.01], (1e-3, -5e-4));
        for (c, r) in [(0.0, 0.0), (639.0, 239.0), (319.5, 119.5), (10.0, 200.0)] {
            let (x, y) = l.undistort(c, r);
            let (dx, dy) = l.distort((x, y));
            let back = (dx * 600.0 + 319.5, dy * 610.0 + 119.5);
            assert!(
                (back.0 - c).abs() < 1e-6 && (back.1 - r).abs() < 1e-6,
                "{c},{r} -> {back:?}"
            );
        }
        // Barrel distortion (k1 < 0) pulls the corners in: undistorted they lie further out.
        let (x, _) = l.undistort(0.0, 119.5);
        assert!(x < -319.5 / 600.0);
    }

    #[test]
    fn without_distortion_the_pinhole_is_unchanged() {
        let l = lens([0.0; 3], (0.0, 0.0));
        assert!(!l.distorted());
        assert_eq!(l.undistort(319.5 + 600.0, 119.5), (1.0, 0.0));
        assert_eq!(l.plumb_bob(), [0.0; 5]);
    }
}
