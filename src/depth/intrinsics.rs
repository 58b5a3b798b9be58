//! The camera's intrinsics of a scene file's camera, in ROS's `camera_info` form
//! ([`CameraInfo`], a wire type of `pptof_protocol`, which also states the camera optical
//! frame the point clouds are given in: x right, y down, z forward, metres).
//!
//! ROS counts pixel coordinates from the centre of the top-left pixel, so its cx is the
//! scene's principal point (counted from the sensor's corner) minus half a pixel. Scene
//! cameras are pinholes: the distortion is zero.

use pptof_protocol::camera_info::CameraInfo;

/// The intrinsics of a scene file's camera.
pub fn from_scene(cfg: &hw_sim::scene::SceneConfig) -> CameraInfo {
    let k = &cfg.camera;
    let (px, py) = cfg.camera().principal_point;
    CameraInfo::pinhole(
        k.width,
        k.height,
        (
            k.focal_length_m / k.pixel_pitch_m[0],
            k.focal_length_m / k.pixel_pitch_m[1],
        ),
        (px - 0.5, py - 0.5),
    )
}
