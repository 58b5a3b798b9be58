//! Depth images and point clouds for other tools: 16-bit PNG in millimetres (0 = invalid,
//! the convention of RealSense and Kinect tools) and binary PLY point clouds.

use hw_sim::geometry::Vec3;
use std::io::Write;
use std::path::Path;

/// Largest depth a 16-bit millimetre image holds, metres.
pub const PNG16_MAX_M: f64 = 65.535;

/// Write `depth_m` (row-major H x W, metres; NaN or out of range = invalid) as a 16-bit
/// grayscale PNG of millimetres, 0 where invalid.
pub fn write_depth_png(
    path: &Path,
    width: usize,
    height: usize,
    depth_m: &[f64],
) -> std::io::Result<()> {
    let mut data = Vec::with_capacity(width * height * 2);
    for &d in depth_m {
        let mm = if d.is_finite() && d > 0.0 && d <= PNG16_MAX_M {
            (d * 1000.0).round() as u16
        } else {
            0
        };
        data.extend_from_slice(&mm.to_be_bytes());
    }
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut enc = png::Encoder::new(file, width as u32, height as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    let mut w = enc.write_header().map_err(std::io::Error::other)?;
    w.write_image_data(&data).map_err(std::io::Error::other)
}

/// Write points (metres) with an intensity as a binary little-endian PLY.
pub fn write_ply(path: &Path, points: &[(Vec3, f32)]) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    write!(
        f,
        "ply\nformat binary_little_endian 1.0\ncomment pptof point cloud, metres\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\nproperty float intensity\nend_header\n",
        points.len()
    )?;
    for (p, i) in points {
        for v in [p.x as f32, p.y as f32, p.z as f32, *i] {
            f.write_all(&v.to_le_bytes())?;
        }
    }
    f.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trips_millimetres_and_marks_invalid_zero() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        write_depth_png(&p, 3, 2, &[0.25, 0.2704, f64::NAN, -1.0, 70.0, 1.0]).unwrap();
        let dec = png::Decoder::new(std::fs::File::open(&p).unwrap());
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!(
            (info.width, info.height, info.bit_depth),
            (3, 2, png::BitDepth::Sixteen)
        );
        let v: Vec<u16> = buf
            .chunks(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect();
        assert_eq!(v, vec![250, 270, 0, 0, 0, 1000]);
    }

    #[test]
    fn ply_header_counts_the_points() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.ply");
        write_ply(
            &p,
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
        let body = &bytes[text.find("end_header\n").unwrap() + 11..];
        assert_eq!(body.len(), 2 * 4 * 4);
        assert_eq!(f32::from_le_bytes(body[8..12].try_into().unwrap()), 3.0);
    }
}
