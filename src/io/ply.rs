//! Point clouds for other tools: binary little-endian PLY, metres, in the frame the header's
//! comment names.

use pptof_base::geometry::Vec3;
use std::io::Write;
use std::path::Path;

/// The frame a cloud's coordinates are in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CloudFrame {
    /// The camera optical frame: x right, y down, z forward, origin at the camera (ROS REP
    /// 103/105), the frame `camera_info.yaml` reprojects into.
    Camera,
    /// The bench's rail frame: the scene file's x, y, z (its camera's right need not be
    /// +x).
    World,
}

impl CloudFrame {
    /// The header's comment line.
    fn comment(self) -> &'static str {
        match self {
            CloudFrame::Camera => {
                "frame camera_optical (x right, y down, z forward, origin at the camera), metres"
            }
            CloudFrame::World => "frame world (the scene file's bench coordinates), metres",
        }
    }
}

/// Write points (metres, in `frame`) with an intensity as a binary little-endian PLY.
pub fn write_ply(path: &Path, frame: CloudFrame, points: &[(Vec3, f32)]) -> std::io::Result<()> {
    crate::io::whole::write_whole(path, |f| write_points(f, frame, points))
}

/// The cloud as PLY into `f`.
fn write_points(
    f: &mut impl Write,
    frame: CloudFrame,
    points: &[(Vec3, f32)],
) -> std::io::Result<()> {
    write!(
        f,
        "ply\nformat binary_little_endian 1.0\ncomment pptof point cloud\ncomment {}\n\
         element vertex {}\n\
         property float x\nproperty float y\nproperty float z\nproperty float intensity\nend_header\n",
        frame.comment(),
        points.len()
    )?;
    for (p, i) in points {
        for v in [p.x as f32, p.y as f32, p.z as f32, *i] {
            f.write_all(&v.to_le_bytes())?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ply_header_counts_the_points_and_names_the_frame() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.ply");
        write_ply(
            &p,
            CloudFrame::Camera,
            &[
                (Vec3::new(1.0, 2.0, 3.0), 0.5),
                (Vec3::new(0.0, 0.0, 0.25), 1.0),
            ],
        )
        .unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let text = String::from_utf8_lossy(&bytes);
        assert!(text.starts_with("ply\nformat binary_little_endian 1.0\n"));
        assert!(text.contains("element vertex 2\n"));
        assert!(text.contains("comment frame camera_optical (x right, y down, z forward"));
        let body = &bytes[text.find("end_header\n").unwrap() + 11..];
        assert_eq!(body.len(), 2 * 4 * 4);
        assert_eq!(f32::from_le_bytes(body[8..12].try_into().unwrap()), 3.0);
    }
}
