//! The pinhole camera: pose, intrinsics and per-pixel rays.
//!
//! Camera frame: z forward along the optical axis, x to the right of the image, y down
//! the image (right-handed). Pixel (col, row) has its centre at image coordinates
//! (col + 0.5, row + 0.5); the principal point (cx, cy) is in the same coordinates, so the
//! default (W/2, H/2) is the centre of the sensor. The ray of a pixel is
//! d_c = ((col + 0.5 - cx) p_x / f, (row + 0.5 - cy) p_y / f, 1), normalised.

use pptof_base::geometry::{Ray, Vec3};

/// A pinhole camera with a square-grid sensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Centre of projection R, metres (world).
    pub position: Vec3,
    /// Unit axes of the camera frame in world coordinates: right, down, forward.
    pub axes: [Vec3; 3],
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Focal length f, metres.
    pub focal_length: f64,
    /// Pixel pitch (p_x, p_y), metres.
    pub pitch: (f64, f64),
    /// Principal point (cx, cy), pixels.
    pub principal_point: (f64, f64),
    /// Diameter of the lens aperture, metres (collects the light, see [`crate::pixel`]).
    pub aperture_diameter: f64,
}

impl Camera {
    /// Camera frame axes looking from `position` at `look_at`, with `up` the world
    /// direction that appears upward in the image. `None` if the view direction is zero or
    /// parallel to `up`.
    pub fn axes_looking_at(position: Vec3, look_at: Vec3, up: Vec3) -> Option<[Vec3; 3]> {
        let forward = (look_at - position).unit()?;
        let right = forward.cross(up).unit()?;
        let down = forward.cross(right);
        Some([right, down, forward])
    }

    /// Unit direction of pixel (col, row) in the camera frame.
    pub fn direction_camera(&self, col: usize, row: usize) -> Vec3 {
        self.direction_at(col as f64 + 0.5, row as f64 + 0.5)
    }

    /// Unit direction through the sensor point (u, v), in pixels from the sensor's
    /// corner ((col + 0.5, row + 0.5) is a pixel's centre), in the camera frame.
    pub fn direction_at(&self, u: f64, v: f64) -> Vec3 {
        let (cx, cy) = self.principal_point;
        let x = (u - cx) * self.pitch.0 / self.focal_length;
        let y = (v - cy) * self.pitch.1 / self.focal_length;
        Vec3::new(x, y, 1.0) * (1.0 / (x * x + y * y + 1.0).sqrt())
    }

    /// Camera-frame vector to world.
    pub fn to_world(&self, v: Vec3) -> Vec3 {
        self.axes[0] * v.x + self.axes[1] * v.y + self.axes[2] * v.z
    }

    /// The ray of pixel (col, row) in world coordinates.
    pub fn ray(&self, col: usize, row: usize) -> Ray {
        Ray {
            origin: self.position,
            dir: self.to_world(self.direction_camera(col, row)),
        }
    }

    /// z-depth (distance along the optical axis) of a world point, metres.
    pub fn depth_of(&self, p: Vec3) -> f64 {
        (p - self.position).dot(self.axes[2])
    }

    /// cos(alpha): cosine of the angle between the pixel's ray and the optical axis.
    pub fn cos_off_axis(&self, col: usize, row: usize) -> f64 {
        self.direction_camera(col, row).z
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> Camera {
        let position = Vec3::new(0.07, 0.215, 0.60);
        Camera {
            position,
            axes: Camera::axes_looking_at(
                position,
                Vec3::new(0.07, 0.215, 0.85),
                Vec3::new(0.0, 1.0, 0.0),
            )
            .unwrap(),
            width: 640,
            height: 240,
            focal_length: 0.025,
            pitch: (10e-6, 10e-6),
            principal_point: (320.0, 120.0),
            aperture_diameter: 0.0125,
        }
    }

    #[test]
    fn axes_are_right_handed_and_image_up_is_world_up() {
        let c = cam();
        let [r, d, f] = c.axes;
        assert!((r.cross(d) - f).norm() < 1e-15);
        assert!(
            (d - Vec3::new(0.0, -1.0, 0.0)).norm() < 1e-15,
            "image down is world -y"
        );
        assert!(Camera::axes_looking_at(
            Vec3::default(),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0)
        )
        .is_none());
    }

    #[test]
    fn pixel_rays_follow_the_pinhole_model() {
        let c = cam();
        // The four pixels around the principal point straddle the optical axis symmetrically.
        let a = c.direction_camera(319, 119);
        let b = c.direction_camera(320, 120);
        assert!((a.x + b.x).abs() < 1e-18 && (a.y + b.y).abs() < 1e-18);
        // Pixel (0, 0): x = (0.5 - 320) * 10 um / 25 mm.
        let d = c.direction_camera(0, 0);
        let x = -319.5 * 10e-6 / 0.025;
        let y = -119.5 * 10e-6 / 0.025;
        assert!((d.x / d.z - x).abs() < 1e-15 && (d.y / d.z - y).abs() < 1e-15);
        assert!((d.norm() - 1.0).abs() < 1e-15);
        // A point on a pixel's ray projects back to that pixel's centre.
        let p = c.ray(100, 50).at(0.3);
        let local = p - c.position;
        let (u, v, w) = (
            local.dot(c.axes[0]),
            local.dot(c.axes[1]),
            local.dot(c.axes[2]),
        );
        assert!((u / w * 0.025 / 10e-6 + 320.0 - 100.5).abs() < 1e-9);
        assert!((v / w * 0.025 / 10e-6 + 120.0 - 50.5).abs() < 1e-9);
    }
}
