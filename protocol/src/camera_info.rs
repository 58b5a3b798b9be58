//! The camera's intrinsics in ROS's `sensor_msgs/CameraInfo` form (`camera_info.yaml`), and
//! the camera optical frame the point clouds are given in.
//!
//! The optical frame (ROS REP 103/105): x right, y down, z forward along the optical axis,
//! metres, origin at the camera's centre of projection R. A pixel (col, row) with z-depth
//! z (eq. 22's z, the distance along the optical axis) is the point
//! ((col - cx) z / fx, (row - cy) z / fy, z): ROS counts pixel coordinates from the centre
//! of the top-left pixel, so its cx is the scene's principal point (counted from the
//! sensor's corner) minus half a pixel. The simulated and scene cameras are pinholes, so the
//! distortion (plumb_bob: k1, k2, t1, t2, k3) is zero, unless a camera's calibrated lens
//! (`pptof_base::lens`, Royale's) replaces the pinhole. A scene file's camera gives its
//! pinhole through pptof's `depth::intrinsics::from_scene`.

use serde::{Deserialize, Serialize};

/// A camera's intrinsics, the fields of ROS's camera_info (row-major matrices).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub image_width: usize,
    pub image_height: usize,
    /// K = [fx 0 cx; 0 fy cy; 0 0 1], pixels.
    pub camera_matrix: [f64; 9],
    /// `plumb_bob`: distortion_coefficients are k1, k2, t1, t2, k3.
    pub distortion_model: String,
    pub distortion_coefficients: [f64; 5],
    /// R: identity for a single camera.
    pub rectification_matrix: [f64; 9],
    /// P = [fx 0 cx 0; 0 fy cy 0; 0 0 1 0].
    pub projection_matrix: [f64; 12],
}

impl CameraInfo {
    /// A distortion-free pinhole: focal lengths over pixel pitch (fx, fy) and the principal
    /// point in ROS's pixel coordinates (cx, cy), pixels.
    pub fn pinhole(width: usize, height: usize, f: (f64, f64), c: (f64, f64)) -> CameraInfo {
        let (fx, fy) = f;
        let (cx, cy) = c;
        CameraInfo {
            image_width: width,
            image_height: height,
            camera_matrix: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            distortion_model: "plumb_bob".into(),
            distortion_coefficients: [0.0; 5],
            rectification_matrix: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            projection_matrix: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        }
    }

    /// The intrinsics of a calibrated lens (its plumb-bob distortion included).
    pub fn from_lens(width: usize, height: usize, lens: &pptof_base::lens::Lens) -> CameraInfo {
        CameraInfo {
            distortion_coefficients: lens.plumb_bob(),
            ..CameraInfo::pinhole(width, height, lens.focal_px, lens.centre_px)
        }
    }

    /// (fx, fy), pixels.
    pub fn focal(&self) -> (f64, f64) {
        (self.camera_matrix[0], self.camera_matrix[4])
    }

    /// (cx, cy), pixels from the centre of the top-left pixel.
    pub fn centre(&self) -> (f64, f64) {
        (self.camera_matrix[2], self.camera_matrix[5])
    }

    /// The optical-frame point (m) of pixel (col, row) at z-depth `z` (m).
    pub fn point(&self, col: usize, row: usize, z: f64) -> [f64; 3] {
        let (fx, fy) = self.focal();
        let (cx, cy) = self.centre();
        [(col as f64 - cx) * z / fx, (row as f64 - cy) * z / fy, z]
    }

    /// The file `camera_info.yaml`, as ROS's camera_calibration_parsers write it.
    pub fn to_yaml(&self, camera_name: &str) -> String {
        let matrix = |rows: usize, cols: usize, data: &[f64]| {
            let values: Vec<String> = data.iter().map(|v| format!("{v:?}")).collect();
            format!(
                "\n  rows: {rows}\n  cols: {cols}\n  data: [{}]",
                values.join(", ")
            )
        };
        format!(
            "# pptof camera intrinsics (ROS sensor_msgs/CameraInfo); pixel coordinates from\n\
             # the centre of the top-left pixel; the optical frame is x right, y down, z forward.\n\
             image_width: {}\nimage_height: {}\ncamera_name: {camera_name}\n\
             camera_matrix:{}\ndistortion_model: {}\ndistortion_coefficients:{}\n\
             rectification_matrix:{}\nprojection_matrix:{}\n",
            self.image_width,
            self.image_height,
            matrix(3, 3, &self.camera_matrix),
            self.distortion_model,
            matrix(1, 5, &self.distortion_coefficients),
            matrix(3, 3, &self.rectification_matrix),
            matrix(3, 4, &self.projection_matrix),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_yaml_has_every_camera_info_field_with_its_shape() {
        let c = CameraInfo::pinhole(640, 240, (2500.0, 2500.0), (319.5, 119.5));
        let y = c.to_yaml("pptof");
        for key in [
            "image_width: 640\n",
            "image_height: 240\n",
            "camera_name: pptof\n",
            "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [2500.0, 0.0, 319.5, 0.0, 2500.0, 119.5, 0.0, 0.0, 1.0]\n",
            "distortion_model: plumb_bob\n",
            "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0.0, 0.0, 0.0, 0.0, 0.0]\n",
            "rectification_matrix:\n  rows: 3\n  cols: 3\n",
            "projection_matrix:\n  rows: 3\n  cols: 4\n  data: [2500.0, 0.0, 319.5, 0.0, 0.0, 2500.0, 119.5, 0.0, 0.0, 0.0, 1.0, 0.0]\n",
        ] {
            assert!(y.contains(key), "{key:?} not in\n{y}");
        }
    }

    #[test]
    fn a_point_projects_back_onto_its_pixel() {
        let c = CameraInfo::pinhole(80, 30, (312.5, 300.0), (39.5, 14.5));
        for (col, row, z) in [(0, 0, 0.25), (79, 29, 1.5), (40, 15, 0.3)] {
            let [x, y, zz] = c.point(col, row, z);
            assert_eq!(zz, z);
            let u = x / z * 312.5 + 39.5;
            let v = y / z * 300.0 + 14.5;
            assert!((u - col as f64).abs() < 1e-12 && (v - row as f64).abs() < 1e-12);
        }
    }
}
