//! The PMD board's USB wire format, version 1: ours, since no public one exists
//! (docs/pmd-usb-protocol.md). Written once here for the driver; the simulated board in
//! hw-sim implements the same text independently, and tests check that they agree.
//!
//! Frames on bulk endpoint 0x81, little-endian:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `PMDF` |
//! | 4 | 1 | version (1) |
//! | 5 | 1 | flags: bit 0 external reference, bit 1 test pattern |
//! | 6 | 2 | header length (40) |
//! | 8 | 4 | sequence |
//! | 12 | 8 | timestamp, µs of the board's clock at the start of exposure |
//! | 20 | 2 | width |
//! | 22 | 2 | height |
//! | 24 | 4 | exposure, µs |
//! | 28 | 4 | payload length |
//! | 32 | 4 | reserved (0) |
//! | 36 | 4 | CRC-32 of bytes 0..36 |
//! | 40 | n | payload: tap A, tap B (12-bit, two pixels in 3 bytes), metadata row (width u16) |
//! | 40 + n | 4 | CRC-32 of the payload |
//!
//! Vendor control requests: 0x01 read register (wValue = address, 2 bytes big-endian in),
//! 0x02 write register (2 bytes big-endian out), 0x10 device info (7 bytes: protocol
//! version u8, firmware u16, width u16, height u16, little-endian), 0x11 start streaming,
//! 0x12 stop streaming.

/// Frame magic.
pub const MAGIC: [u8; 4] = *b"PMDF";
/// Wire format version.
pub const VERSION: u8 = 1;
/// Header length, bytes.
pub const HEADER_LEN: usize = 40;
/// Largest width or height a header may claim.
pub const MAX_SIDE: usize = 4096;
/// Bulk endpoint of the frame stream.
pub const BULK_ENDPOINT: u8 = 0x81;

/// Vendor requests.
pub const REQ_READ_REG: u8 = 0x01;
pub const REQ_WRITE_REG: u8 = 0x02;
pub const REQ_INFO: u8 = 0x10;
pub const REQ_START: u8 = 0x11;
pub const REQ_STOP: u8 = 0x12;

/// Registers of our map (16-bit).
pub const REG_EXPOSURE_US: u16 = 0xA000;
pub const REG_FRAME_RATE_CENTI_HZ: u16 = 0xA001;
pub const REG_MODULATION: u16 = 0xA002;
pub const REG_CHIP_ID: u16 = 0xA0FF;
/// `REG_MODULATION` values.
pub const MODULATION_INTERNAL: u16 = 0;
pub const MODULATION_EXTERNAL: u16 = 1;
/// What `REG_CHIP_ID` reads on an IRS2877C.
pub const CHIP_ID_IRS2877C: u16 = 0x2877;
/// Flags.
pub const FLAG_EXTERNAL_REFERENCE: u8 = 1;

/// One raw frame: both taps as 12-bit values and the metadata row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawFrame {
    pub sequence: u32,
    pub timestamp_us: u64,
    pub flags: u8,
    pub width: usize,
    pub height: usize,
    pub exposure_us: u32,
    pub tap_a: Vec<u16>,
    pub tap_b: Vec<u16>,
    pub metadata: Vec<u16>,
}

/// Bytes of a packed 12-bit plane of `n` pixels.
pub fn packed_len(n: usize) -> usize {
    n.div_ceil(2) * 3
}

/// Payload length for a frame of `width` x `height`.
pub fn payload_len(width: usize, height: usize) -> usize {
    2 * packed_len(width * height) + 2 * width
}

/// Unpack 12-bit values (two in three bytes: lo8(a), hi4(a) | lo4(b) << 4, hi8(b)).
pub fn unpack12(bytes: &[u8], n: usize, out: &mut Vec<u16>) {
    out.clear();
    for c in bytes.chunks_exact(3) {
        out.push(c[0] as u16 | ((c[1] as u16 & 0x0F) << 8));
        out.push((c[1] as u16 >> 4) | ((c[2] as u16) << 4));
    }
    out.truncate(n);
}

/// Pack 12-bit values (the inverse of [`unpack12`]; values are masked to 12 bits).
pub fn pack12(values: &[u16], out: &mut Vec<u8>) {
    for pair in values.chunks(2) {
        let a = pair[0] & 0x0FFF;
        let b = pair.get(1).copied().unwrap_or(0) & 0x0FFF;
        out.extend_from_slice(&[
            (a & 0xFF) as u8,
            ((a >> 8) as u8) | (((b & 0x0F) as u8) << 4),
            (b >> 4) as u8,
        ]);
    }
}

/// CRC-32 (IEEE, reflected, as zlib and Ethernet).
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(bytes);
    h.finalize()
}

/// Encode a frame (the driver never sends frames; tests and tools use this).
pub fn encode(f: &RawFrame) -> Vec<u8> {
    let mut payload = Vec::with_capacity(payload_len(f.width, f.height));
    pack12(&f.tap_a, &mut payload);
    pack12(&f.tap_b, &mut payload);
    for &m in &f.metadata {
        payload.extend_from_slice(&m.to_le_bytes());
    }
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len() + 4);
    out.extend_from_slice(&MAGIC);
    out.push(VERSION);
    out.push(f.flags);
    out.extend_from_slice(&(HEADER_LEN as u16).to_le_bytes());
    out.extend_from_slice(&f.sequence.to_le_bytes());
    out.extend_from_slice(&f.timestamp_us.to_le_bytes());
    out.extend_from_slice(&(f.width as u16).to_le_bytes());
    out.extend_from_slice(&(f.height as u16).to_le_bytes());
    out.extend_from_slice(&f.exposure_us.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    let c = crc32(&out);
    out.extend_from_slice(&c.to_le_bytes());
    out.extend_from_slice(&payload);
    out.extend_from_slice(&crc32(&payload).to_le_bytes());
    out
}

/// Counters of what the assembler threw away.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AssemblerStats {
    /// Frames delivered.
    pub frames: u64,
    /// Bytes skipped while looking for a frame start.
    pub skipped_bytes: u64,
    /// Headers rejected (bad version, size or CRC).
    pub bad_headers: u64,
    /// Whole frames rejected for a bad payload CRC.
    pub bad_payloads: u64,
}

/// Reassembles frames from bulk transfers of any size; a pure function of the bytes pushed.
#[derive(Debug, Default)]
pub struct FrameAssembler {
    buf: Vec<u8>,
    pub stats: AssemblerStats,
}

fn u16_at(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}
fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

impl FrameAssembler {
    pub fn new() -> FrameAssembler {
        FrameAssembler::default()
    }

    /// Bytes held waiting for the rest of a frame.
    pub fn pending(&self) -> usize {
        self.buf.len()
    }

    /// Add received bytes; return the frames they complete.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<RawFrame> {
        self.buf.extend_from_slice(bytes);
        let mut frames = Vec::new();
        let mut pos = 0;
        loop {
            // Find the magic.
            let rest = &self.buf[pos..];
            let Some(start) = rest.windows(4).position(|w| w == MAGIC) else {
                // Keep up to 3 bytes that may begin a magic.
                let keep = rest.len().min(3);
                let drop = rest.len() - keep;
                self.stats.skipped_bytes += drop as u64;
                pos += drop;
                break;
            };
            self.stats.skipped_bytes += start as u64;
            pos += start;
            let b = &self.buf[pos..];
            if b.len() < HEADER_LEN {
                break;
            }
            let (w, h) = (u16_at(b, 20) as usize, u16_at(b, 22) as usize);
            let plen = u32_at(b, 28) as usize;
            let header_ok = b[4] == VERSION
                && u16_at(b, 6) as usize == HEADER_LEN
                && (1..=MAX_SIDE).contains(&w)
                && (1..=MAX_SIDE).contains(&h)
                && plen == payload_len(w, h)
                && crc32(&b[..36]) == u32_at(b, 36);
            if !header_ok {
                self.stats.bad_headers += 1;
                self.stats.skipped_bytes += 1;
                pos += 1;
                continue;
            }
            let total = HEADER_LEN + plen + 4;
            if b.len() < total {
                break;
            }
            let payload = &b[HEADER_LEN..HEADER_LEN + plen];
            if crc32(payload) != u32_at(b, HEADER_LEN + plen) {
                self.stats.bad_payloads += 1;
                pos += total;
                continue;
            }
            let n = w * h;
            let pl = packed_len(n);
            let mut tap_a = Vec::with_capacity(n);
            let mut tap_b = Vec::with_capacity(n);
            unpack12(&payload[..pl], n, &mut tap_a);
            unpack12(&payload[pl..2 * pl], n, &mut tap_b);
            let metadata = payload[2 * pl..]
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect();
            frames.push(RawFrame {
                sequence: u32_at(b, 8),
                timestamp_us: u64::from_le_bytes(b[12..20].try_into().expect("8 bytes")),
                flags: b[5],
                width: w,
                height: h,
                exposure_us: u32_at(b, 24),
                tap_a,
                tap_b,
                metadata,
            });
            self.stats.frames += 1;
            pos += total;
        }
        self.buf.drain(..pos);
        frames
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pptof_base::rng::Rng;

    fn frame(seq: u32, w: usize, h: usize, rng: &mut Rng) -> RawFrame {
        RawFrame {
            sequence: seq,
            timestamp_us: 200_000 * seq as u64,
            flags: FLAG_EXTERNAL_REFERENCE,
            width: w,
            height: h,
            exposure_us: 5000,
            tap_a: (0..w * h).map(|_| rng.below(4096) as u16).collect(),
            tap_b: (0..w * h).map(|_| rng.below(4096) as u16).collect(),
            metadata: (0..w).map(|i| i as u16).collect(),
        }
    }

    #[test]
    fn twelve_bit_packing_round_trips() {
        let v: Vec<u16> = vec![0, 4095, 1, 2048, 0x0ABC, 7];
        let mut p = Vec::new();
        pack12(&v, &mut p);
        assert_eq!(p.len(), 9);
        let mut u = Vec::new();
        unpack12(&p, v.len(), &mut u);
        assert_eq!(u, v);
    }

    #[test]
    fn frames_split_anywhere_reassemble() {
        let mut rng = Rng::new(1);
        let frames: Vec<RawFrame> = (0..3).map(|s| frame(s, 17, 5, &mut rng)).collect();
        let bytes: Vec<u8> = frames.iter().flat_map(encode).collect();
        for chunk in [1, 2, 7, 64, 1000, bytes.len()] {
            let mut a = FrameAssembler::new();
            let got: Vec<RawFrame> = bytes.chunks(chunk).flat_map(|c| a.push(c)).collect();
            assert_eq!(got, frames, "chunk {chunk}");
            assert_eq!(
                a.stats.skipped_bytes + a.stats.bad_headers + a.stats.bad_payloads,
                0
            );
            assert_eq!(a.pending(), 0);
        }
    }

    #[test]
    fn corruption_is_counted_and_the_stream_resynchronises() {
        let mut rng = Rng::new(2);
        let frames: Vec<RawFrame> = (0..4).map(|s| frame(s, 8, 4, &mut rng)).collect();
        let mut bytes = b"junk".to_vec();
        let mut offsets = Vec::new();
        for f in &frames {
            offsets.push(bytes.len());
            bytes.extend(encode(f));
        }
        bytes[offsets[1] + HEADER_LEN + 5] ^= 0xFF; // payload of frame 1
        bytes[offsets[2] + 9] ^= 0x01; // header of frame 2
        let mut a = FrameAssembler::new();
        let got = a.push(&bytes);
        assert_eq!(
            got.iter().map(|f| f.sequence).collect::<Vec<_>>(),
            vec![0, 3]
        );
        assert_eq!(a.stats.bad_payloads, 1);
        assert!(a.stats.bad_headers >= 1);
        assert!(a.stats.skipped_bytes >= 4);
    }

    #[test]
    fn any_byte_sequence_yields_frames_or_counted_rejects_never_a_panic() {
        let mut rng = Rng::new(3);
        let good = encode(&frame(9, 4, 2, &mut rng));
        for _ in 0..2_000 {
            let mut a = FrameAssembler::new();
            let n = rng.below(400) as usize;
            let mut bytes: Vec<u8> = (0..n).map(|_| rng.below(256) as u8).collect();
            // Sprinkle magics, headers and pieces of a good frame to reach deep paths.
            if rng.bit() {
                let at = rng.below(bytes.len() as u64 + 1) as usize;
                let cut = rng.below(good.len() as u64 + 1) as usize;
                bytes.splice(at..at, good[..cut].iter().copied());
            }
            if rng.bit() && bytes.len() > 8 {
                let at = rng.below(bytes.len() as u64 - 4) as usize;
                bytes[at..at + 4].copy_from_slice(&MAGIC);
            }
            let mut got = 0;
            for c in bytes.chunks(1 + rng.below(50) as usize) {
                got += a.push(c).len();
            }
            assert_eq!(got as u64, a.stats.frames);
            assert!(a.pending() <= bytes.len());
        }
    }
}
