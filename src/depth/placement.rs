//! Total path -> 3-D point -> z-depth for every pixel of a frame (eqs. 20-22), with the
//! bench geometry of a scene file: the observation vectors are computed once, d_o is
//! subtracted first, and a pixel whose geometry is degenerate is flagged, never inf.

use super::frame::{DepthFrame, OutputSlices};
use super::geometry::{Bistatic, PixelRays, RayTerms};
use super::Validity;
use hw_sim::scene::SceneConfig;
use pptof_base::geometry::Vec3;
use pptof_protocol::camera_info::CameraInfo;

/// The bench geometry of one camera.
#[derive(Debug, Clone)]
pub struct Placement {
    pub width: usize,
    pub height: usize,
    rays: PixelRays,
    geo: Bistatic,
    /// Unit observation vector of each pixel, row-major.
    directions: Vec<Vec3>,
    /// Each pixel's terms of eq. 22 and the z component of its direction (u . forward).
    terms: Vec<RayTerms>,
    forward: Vec<f64>,
    /// The pinhole's intrinsics in camera_info form.
    info: CameraInfo,
    /// Depth offset d_o of eq. 21, m.
    pub depth_offset_m: f64,
    /// Whether a lens with distortion replaced the pinhole: the camera-frame points then
    /// follow the undistorted rays, not camera_info's pinhole.
    lens_distorted: bool,
}

impl Placement {
    /// From a scene's camera and emitter; `depth_offset_m` overrides the scene's d_o.
    pub fn from_scene(cfg: &SceneConfig, depth_offset_m: Option<f64>) -> Placement {
        let k = &cfg.camera;
        let cam = cfg.camera();
        let rays = PixelRays {
            width: k.width,
            height: k.height,
            focal_px: (
                k.focal_length_m / k.pixel_pitch_m[0],
                k.focal_length_m / k.pixel_pitch_m[1],
            ),
            principal: cam.principal_point,
            axes: cam.axes,
        };
        let directions: Vec<Vec3> = (0..k.height)
            .flat_map(|r| (0..k.width).map(move |c| (c, r)))
            .map(|(c, r)| rays.direction(c, r))
            .collect();
        let geo = Bistatic {
            emitter: cfg.emitter.position_m,
            camera: k.position_m,
        };
        Placement {
            width: k.width,
            height: k.height,
            terms: directions.iter().map(|&u| geo.ray_terms(u)).collect(),
            forward: directions.iter().map(|&u| u.dot(rays.axes[2])).collect(),
            geo,
            info: super::intrinsics::from_scene(cfg),
            rays,
            directions,
            depth_offset_m: depth_offset_m.unwrap_or(cfg.scene.depth_offset_m),
            lens_distorted: false,
        }
    }

    /// The same bench seen through a calibrated `lens` instead of the scene's pinhole:
    /// each pixel's observation vector is its undistorted ray, and camera_info carries
    /// the lens (distortion included).
    pub fn with_lens(mut self, lens: &pptof_base::lens::Lens) -> Placement {
        let axes = self.rays.axes;
        self.directions = (0..self.height)
            .flat_map(|r| (0..self.width).map(move |c| (c, r)))
            .map(|(c, r)| {
                let (x, y) = lens.undistort(c as f64, r as f64);
                let u = axes[0] * x + axes[1] * y + axes[2];
                u * (1.0 / u.dot(u).sqrt())
            })
            .collect();
        self.terms = self
            .directions
            .iter()
            .map(|&u| self.geo.ray_terms(u))
            .collect();
        self.forward = self.directions.iter().map(|&u| u.dot(axes[2])).collect();
        self.rays.focal_px = lens.focal_px;
        self.rays.principal = (lens.centre_px.0 + 0.5, lens.centre_px.1 + 0.5);
        self.info = CameraInfo::from_lens(self.width, self.height, lens);
        self.lens_distorted = lens.distorted();
        self
    }

    /// The camera's position R, m.
    pub fn camera(&self) -> Vec3 {
        self.geo.camera
    }

    /// The emitter's position E, m.
    pub fn emitter(&self) -> Vec3 {
        self.geo.emitter
    }

    /// Place every valid pixel of `frame`: `sink(index, point, z)` for each placed pixel.
    /// Pixels whose path admits no point (eq. 22's degenerate cases) become
    /// `DegenerateGeometry`, with NaN path and bound.
    pub fn place(&self, frame: &mut DepthFrame, sink: impl FnMut(usize, Vec3, f64)) {
        assert_eq!((frame.width, frame.height), (self.width, self.height));
        self.place_block(0, &mut frame.slices(), sink);
    }

    /// [`Placement::place`] for the pixels `first..first + out.path_m.len()` of a frame
    /// (`out` their slices), so the threads that estimated a frame's blocks can place them;
    /// `sink` gets frame indices.
    pub fn place_block(
        &self,
        first: usize,
        out: &mut OutputSlices,
        mut sink: impl FnMut(usize, Vec3, f64),
    ) {
        let n = out.path_m.len();
        assert!(first + n <= self.directions.len(), "block inside the frame");
        let base = self.geo.baseline();
        let range = first..first + n;
        let pixels = self.directions[range.clone()]
            .iter()
            .zip(&self.terms[range.clone()])
            .zip(&self.forward[range]);
        for (k, ((&u, &terms), &forward)) in pixels.enumerate() {
            if out.validity[k] != Validity::Valid as u8 {
                continue;
            }
            match self
                .geo
                .range_on(out.path_m[k] - self.depth_offset_m, terms, base)
            {
                // T = R + u d_RT (eq. 20); its z-depth is d_RT (u . forward).
                Ok(r) => sink(first + k, self.geo.camera + u * r, r * forward),
                Err(_) => {
                    out.validity[k] = Validity::DegenerateGeometry as u8;
                    out.path_m[k] = f64::NAN;
                    out.crlb_m[k] = f64::NAN;
                }
            }
        }
    }

    /// The camera's intrinsics (camera_info) of this placement's pinhole.
    pub fn camera_info(&self) -> &CameraInfo {
        &self.info
    }

    /// The point of pixel `i` at z-depth `z` (m) in the camera optical frame (x right, y
    /// down, z forward, metres; [`crate::depth::intrinsics`]): the reprojection of the
    /// depth image through [`Placement::camera_info`].
    pub fn camera_point(&self, i: usize, z: f64) -> Vec3 {
        if self.lens_distorted {
            let u = self.directions[i];
            let [a, b, f] = self.rays.axes;
            let s = z / u.dot(f);
            return Vec3::new(u.dot(a) * s, u.dot(b) * s, z);
        }
        let [x, y, z] = self.info.point(i % self.width, i / self.width, z);
        Vec3::new(x, y, z)
    }

    /// The 3-D point of pixel `i` at z-depth `z` (m): the inverse of the z projection.
    pub fn point_at_depth(&self, i: usize, z: f64) -> Vec3 {
        let u = self.directions[i];
        self.geo.camera + u * (z / u.dot(self.rays.axes[2]))
    }

    /// The z-depth (m) at which pixel `i` sees total path `path_m` (d_o included); `None`
    /// where the geometry admits no point.
    pub fn depth_of_path(&self, i: usize, path_m: f64) -> Option<f64> {
        let base = self.geo.baseline();
        self.geo
            .range_on(path_m - self.depth_offset_m, self.terms[i], base)
            .ok()
            .map(|r| r * self.forward[i])
    }

    /// The total path (m, d_o included) of pixel `i`'s ray at z-depth `z`.
    pub fn path_at_depth(&self, i: usize, z: f64) -> f64 {
        let t = self.point_at_depth(i, z);
        (t - self.geo.emitter).norm() + (t - self.geo.camera).norm() + self.depth_offset_m
    }

    /// The largest angle between a pixel's ray and the optical axis, rad.
    pub fn max_off_axis(&self) -> f64 {
        let axis = self.rays.axes[2];
        self.directions
            .iter()
            .map(|u| u.dot(axis).clamp(-1.0, 1.0).acos())
            .fold(0.0, f64::max)
    }

    /// Bounds on the total path (d_o included) of any point whose z-depth is in
    /// [near, far], m: the camera-to-target range r is between z and z / cos(max
    /// off-axis angle), and |E - T| between |r - |E - R|| and r + |E - R|, so the path
    /// r + |E - T| is at least max(|E - R|, 2 r - |E - R|) and at most 2 r + |E - R|.
    pub fn path_bounds(&self, near: f64, far: f64) -> (f64, f64) {
        let b = (self.geo.emitter - self.geo.camera).norm();
        let cos = self.max_off_axis().cos().max(1e-3);
        let (r_lo, r_hi) = (near, far / cos);
        let lo = (2.0 * r_lo - b).max(b);
        let hi = 2.0 * r_hi + b;
        (lo + self.depth_offset_m, hi + self.depth_offset_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pptof_base::lens::Lens;

    fn scene() -> SceneConfig {
        let text = include_str!("../../config/scenes/lifimax-25cm.toml");
        SceneConfig::parse(text, std::path::Path::new("lifimax-25cm.toml")).unwrap()
    }

    /// A lens equal to the scene's pinhole changes nothing; one with distortion moves the
    /// rays off-centre (barrel: further out) and camera_info carries its coefficients.
    #[test]
    fn a_lens_replaces_the_pinhole_and_its_distortion_bends_the_rays() {
        let cfg = scene();
        let pin = Placement::from_scene(&cfg, None);
        let info = pin.camera_info().clone();
        let lens = Lens {
            focal_px: info.focal(),
            centre_px: info.centre(),
            radial: [0.0; 3],
            tangential: (0.0, 0.0),
        };
        let same = pin.clone().with_lens(&lens);
        for i in [0, pin.width - 1, pin.width * pin.height / 2] {
            let (a, b) = (pin.directions[i], same.directions[i]);
            assert!((a - b).dot(a - b) < 1e-24, "pixel {i}");
        }
        assert_eq!(same.camera_info(), &info);
        let barrel = Lens {
            radial: [-0.2, 0.0, 0.0],
            ..lens
        };
        let bent = pin.clone().with_lens(&barrel);
        let corner = 0;
        let forward = pin.rays.axes[2];
        // The corner's undistorted ray leans further from the axis.
        assert!(bent.directions[corner].dot(forward) < pin.directions[corner].dot(forward));
        assert_eq!(
            bent.camera_info().distortion_coefficients,
            [-0.2, 0.0, 0.0, 0.0, 0.0]
        );
        // Its camera-frame point at z lies on that ray.
        let p = bent.camera_point(corner, 0.5);
        let (x, y) = barrel.undistort(0.0, 0.0);
        assert!((p.x - x * 0.5).abs() < 1e-12 && (p.y - y * 0.5).abs() < 1e-12);
    }
}
