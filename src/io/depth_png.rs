//! Depth images for other tools: 16-bit grayscale PNG in millimetres, 0 where invalid (the
//! convention of RealSense and Kinect tools), written by the `image` crate.

use std::path::Path;

/// Largest depth a 16-bit millimetre image holds, metres.
pub const PNG16_MAX_M: f64 = 65.535;

/// Write `depth_m` (row-major H x W, metres; NaN or out of range = invalid) as a 16-bit
/// grayscale PNG of millimetres, 0 where invalid. A valid depth under 0.5 mm is written as
/// 1 mm, so that 0 keeps meaning invalid.
pub fn write_depth_png(
    path: &Path,
    width: usize,
    height: usize,
    depth_m: &[f64],
) -> std::io::Result<()> {
    let mm: Vec<u16> = depth_m
        .iter()
        .map(|&d| {
            if d.is_finite() && d > 0.0 && d <= PNG16_MAX_M {
                ((d * 1000.0).round() as u16).max(1)
            } else {
                0
            }
        })
        .collect();
    let size = |n: usize| u32::try_from(n).map_err(std::io::Error::other);
    let img =
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(size(width)?, size(height)?, mm)
            .ok_or_else(|| {
                std::io::Error::other(format!(
                    "{} depths for a {width} x {height} image",
                    depth_m.len()
                ))
            })?;
    crate::io::whole::write_whole(path, |f| {
        img.write_to(f, image::ImageFormat::Png)
            .map_err(std::io::Error::other)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trips_millimetres_and_marks_invalid_zero() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        write_depth_png(
            &p,
            4,
            2,
            &[0.25, 0.2704, f64::NAN, -1.0, 70.0, 1.0, 1e-4, 0.0],
        )
        .unwrap();
        let img = image::open(&p).unwrap();
        assert_eq!(
            (img.width(), img.height(), img.color()),
            (4, 2, image::ColorType::L16)
        );
        let v: Vec<u16> = img.into_luma16().into_raw();
        // 0.1 mm is valid and rounds to 0: it becomes 1 mm; 0 m itself is invalid.
        assert_eq!(v, vec![250, 270, 0, 0, 0, 1000, 1, 0]);
    }
}
