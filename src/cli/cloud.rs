//! What `grab`, `replay` and `depth --geometry` write beside the depth image: the point
//! cloud (`cloud.ply`, in the frame `--frame` names) and the intrinsics that reproject the
//! depth image into it (`camera_info.yaml`, ROS's camera_info form); and for `depth
//! --geometry` the depth image itself from the paths ([`place`]).

use super::CliError;
use crate::depth::frame::DepthFrame;
use crate::depth::placement::Placement;
use crate::io::npy;
use crate::io::ply::CloudFrame;
use std::path::Path;

/// `--frame`: the cloud's frame.
#[derive(Debug, Clone, clap::Args)]
pub struct FrameArg {
    /// Frame of cloud.ply: `camera` (optical: x right, y down, z forward, metres, the frame
    /// camera_info.yaml reprojects depth.npy into) or `world` (the scene file's bench frame).
    #[arg(long = "frame", value_enum, default_value = "camera")]
    pub frame: CloudFrame,
}

/// Write `cloud.ply` (every `(pixel index, z-depth m, intensity)` of `points`) and
/// `camera_info.yaml` into `out`.
pub fn write_cloud(
    out: &Path,
    placement: &Placement,
    frame: CloudFrame,
    points: impl Iterator<Item = (usize, f64, f32)>,
) -> Result<(), CliError> {
    let cloud: Vec<_> = points
        .map(|(i, z, amp)| {
            let p = match frame {
                CloudFrame::Camera => placement.camera_point(i, z),
                CloudFrame::World => placement.point_at_depth(i, z),
            };
            (p, amp)
        })
        .collect();
    let failed = |name: &str, e: std::io::Error| {
        CliError::Failed(format!("cannot write {}: {e}", out.join(name).display()))
    };
    crate::io::ply::write_ply(&out.join("cloud.ply"), frame, &cloud)
        .map_err(|e| failed("cloud.ply", e))?;
    let yaml = placement.camera_info().to_yaml("pptof");
    crate::io::whole::write_whole(&out.join("camera_info.yaml"), |f| {
        std::io::Write::write_all(f, yaml.as_bytes())
    })
    .map_err(|e| failed("camera_info.yaml", e))
}

/// Place every valid path in 3-D with the scene's camera and emitter (eqs. 20-22).
pub fn place(
    scene: &Path,
    frame: &mut DepthFrame,
    dir: &Path,
    cloud_frame: CloudFrame,
) -> Result<Vec<f64>, CliError> {
    let out = |f: &str| dir.join(f);
    let cfg = hw_sim::scene::SceneConfig::load(scene)?;
    let k = &cfg.camera;
    if (k.width, k.height) != (frame.width, frame.height) {
        return Err(CliError::Input(format!(
            "{}: the camera is {}x{} but the sweep is {}x{}",
            scene.display(),
            k.width,
            k.height,
            frame.width,
            frame.height
        )));
    }
    let placement = Placement::from_scene(&cfg, None);
    let mut depth = vec![f64::NAN; frame.path_m.len()];
    placement.place(frame, |i, _, z| depth[i] = z);
    // The file's float32 values are what the cloud and its reprojection share.
    let depth32: Vec<f32> = depth.iter().map(|&z| z as f32).collect();
    npy::write_f32(&out("depth.npy"), &[frame.height, frame.width], &depth32)?;
    let io = |e: std::io::Error, f: &str| {
        CliError::Failed(format!("cannot write {}: {e}", out(f).display()))
    };
    crate::io::depth_png::write_depth_png(&out("depth.png"), frame.width, frame.height, &depth)
        .map_err(|e| io(e, "depth.png"))?;
    let points = depth32
        .iter()
        .enumerate()
        .filter(|(_, z)| z.is_finite())
        .map(|(i, &z)| (i, z as f64, frame.amplitude[i] as f32));
    write_cloud(dir, &placement, cloud_frame, points)?;
    Ok(depth)
}
