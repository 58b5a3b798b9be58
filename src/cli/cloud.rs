//! What `grab`, `replay` and `depth --geometry` write beside the depth image: the point
//! cloud (`cloud.ply`, in the frame `--frame` names) and the intrinsics that reproject the
//! depth image into it (`camera_info.yaml`, ROS's camera_info form).

use super::CliError;
use crate::depth::placement::Placement;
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
