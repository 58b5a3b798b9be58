//! Depth images for other tools: 16-bit grayscale PNG in millimetres, 0 where invalid (the
//! convention of RealSense and Kinect tools).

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
}
