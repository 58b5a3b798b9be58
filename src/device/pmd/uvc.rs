//! The same board through V4L2, for the UVC firmware variant: decoding its raw frames into
//! the same [`RawFrame`] as the USB path.
//!
//! A V4L2 buffer holds 241 rows of 640 pixels (240 image rows plus the metadata row,
//! docs/hardware.md). Our layout (no public one exists; docs/pmd-usb-protocol.md):
//! each row carries the two taps interleaved per pixel, A0 B0 A1 B1 ..., packed MIPI RAW12
//! style, three bytes per pair: `A[11:4]`, `B[11:4]`, `(B[3:0] << 4) | A[3:0]`. The metadata row
//! carries 1280 12-bit values of which the first `width` are kept; words 2 and 3 hold the
//! exposure in µs (low and high 12 bits). Sequence and timestamp come from the V4L2 buffer.

use super::protocol::RawFrame;

/// Why a buffer is not a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum UvcError {
    #[error("a {width}x{rows} RAW12 buffer has {expected} bytes; this one has {got}")]
    Size {
        width: usize,
        rows: usize,
        expected: usize,
        got: usize,
    },
    #[error("a frame needs at least one image row and the metadata row; got {0} rows")]
    Rows(usize),
}

/// Bytes of one row of `width` pixels (two taps, RAW12).
pub fn row_bytes(width: usize) -> usize {
    width * 3
}

/// Decode one buffer of `width` x `rows` (rows including the metadata row).
pub fn decode(
    buf: &[u8],
    width: usize,
    rows: usize,
    sequence: u32,
    timestamp_us: u64,
) -> Result<RawFrame, UvcError> {
    if rows < 2 {
        return Err(UvcError::Rows(rows));
    }
    let expected = row_bytes(width) * rows;
    if buf.len() != expected {
        return Err(UvcError::Size {
            width,
            rows,
            expected,
            got: buf.len(),
        });
    }
    let height = rows - 1;
    let n = width * height;
    let mut tap_a = Vec::with_capacity(n);
    let mut tap_b = Vec::with_capacity(n);
    let mut metadata = Vec::with_capacity(width);
    for (r, row) in buf.chunks_exact(row_bytes(width)).enumerate() {
        for c in row.chunks_exact(3) {
            let a = ((c[0] as u16) << 4) | (c[2] as u16 & 0x0F);
            let b = ((c[1] as u16) << 4) | (c[2] as u16 >> 4);
            if r < height {
                tap_a.push(a);
                tap_b.push(b);
            } else if metadata.len() < width {
                metadata.push(a);
                if metadata.len() < width {
                    metadata.push(b);
                }
            }
        }
    }
    Ok(RawFrame {
        sequence,
        timestamp_us,
        flags: super::protocol::FLAG_EXTERNAL_REFERENCE,
        width,
        height,
        exposure_us: metadata.get(2).copied().unwrap_or(0) as u32
            | ((metadata.get(3).copied().unwrap_or(0) as u32) << 12),
        tap_a,
        tap_b,
        metadata,
    })
}

/// Encode a frame in the UVC layout (for tests and tools; the inverse of [`decode`]).
pub fn encode(f: &RawFrame) -> Vec<u8> {
    let mut out = Vec::with_capacity(row_bytes(f.width) * (f.height + 1));
    let pair = |out: &mut Vec<u8>, a: u16, b: u16| {
        out.extend_from_slice(&[
            (a >> 4) as u8,
            (b >> 4) as u8,
            (((b & 0xF) << 4) | (a & 0xF)) as u8,
        ]);
    };
    for i in 0..f.width * f.height {
        pair(&mut out, f.tap_a[i] & 0xFFF, f.tap_b[i] & 0xFFF);
    }
    let mut meta = f.metadata.clone();
    meta.resize(2 * f.width, 0);
    for m in meta.chunks(2) {
        pair(&mut out, m[0] & 0xFFF, m[1] & 0xFFF);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_the_documented_layout_and_round_trips() {
        // One pixel pair by hand: A = 0xABC, B = 0x123 -> AB 12 3C.
        let mut buf = vec![0xAB, 0x12, 0x3C];
        buf.extend_from_slice(&[0x00, 0x00, 0x00]); // metadata row of width 1
        let f = decode(&buf, 1, 2, 5, 1000).unwrap();
        assert_eq!(
            (f.tap_a[0], f.tap_b[0], f.sequence, f.height),
            (0xABC, 0x123, 5, 1)
        );
        let mut rng = pptof_base::rng::Rng::new(4);
        let (w, h) = (640, 240);
        let frame = RawFrame {
            sequence: 9,
            timestamp_us: 42,
            flags: 1,
            width: w,
            height: h,
            exposure_us: 5000,
            tap_a: (0..w * h).map(|_| rng.below(4096) as u16).collect(),
            tap_b: (0..w * h).map(|_| rng.below(4096) as u16).collect(),
            metadata: {
                let mut m = vec![0u16; w];
                m[2] = 5000 & 0xFFF;
                m[3] = 5000 >> 12;
                m
            },
        };
        let bytes = encode(&frame);
        assert_eq!(bytes.len(), 640 * 3 * 241);
        assert!(
            decode(&bytes, w, 241, 9, 42).unwrap() == frame,
            "the round trip differs"
        );
    }

    #[test]
    fn wrong_sizes_are_errors() {
        assert!(matches!(
            decode(&[0; 10], 640, 241, 0, 0),
            Err(UvcError::Size { got: 10, .. })
        ));
        assert_eq!(decode(&[], 640, 1, 0, 0), Err(UvcError::Rows(1)));
    }
}
