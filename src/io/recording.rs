//! Recordings of raw sweeps (`pptof record`, `pptof replay`): a file is [`MAGIC`], then
//! the daemon's own messages (docs/socket-protocol.md), each followed by the CRC-32 (IEEE,
//! little-endian) of its bytes: one `Setup` (the depth stage: estimator, reference curve,
//! bench geometry), then one `Raw` per sweep (tagged with its acknowledged delays, board
//! sequence numbers and the threshold in force). A replay runs them through the same depth
//! stage as the daemon (crate::stage).
//!
//! Reading checks every record: its checksum, its delays (on the delayer's 10 ps grid,
//! within 0-50 ns, distinct, as a live sweep's) and its arrays (inside the payload, none
//! overlapping another). A damaged record is named by its index and byte offset and
//! skipped; damage to the framing itself ends the reading there. Recordings written before
//! checksums (no magic: they start with the setup message) are still read, unchecked.

use crate::acquisition::{BenchTime, RawSweep};
use crate::device::delay::DelayPs;
use pptof_protocol::setup::Setup;
use pptof_protocol::wire::{self, Kind, Message, RawHeader, WireError};
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

/// Why a recording could not be read or written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: message {index}: {source}")]
    Wire {
        path: PathBuf,
        index: usize,
        #[source]
        source: WireError,
    },
    #[error("{path}: {problem}")]
    Format { path: PathBuf, problem: String },
    /// One record is damaged but the ones after it can be read: the reader has moved past.
    #[error("{path}: record {index} at byte {offset}: {problem}")]
    Record {
        path: PathBuf,
        index: usize,
        offset: u64,
        problem: String,
    },
}

impl RecordError {
    /// Whether reading can go on after this error (one damaged record, skipped).
    pub fn skippable(&self) -> bool {
        matches!(self, RecordError::Record { .. })
    }
}

/// The first bytes of a recording with checksums.
pub const MAGIC: &[u8; 8] = b"PPTOFRC2";

/// A message as a record: its bytes, then their CRC-32.
fn record_bytes(kind: Kind, header: &impl serde::Serialize, payload: &[u8]) -> Vec<u8> {
    let mut bytes = wire::encode(kind, header, payload);
    let crc = crc32fast::hash(&bytes);
    bytes.extend_from_slice(&crc.to_le_bytes());
    bytes
}

/// Writes a recording: into `FILE.partial` while it is being made, renamed to `FILE` by
/// [`Recorder::finish`]. A recording cut short (a full disk, a file-size limit, a killed
/// recorder) is left as `FILE.partial`, whose whole sweeps replay; `FILE` itself is only
/// ever a finished recording (an older one stays until the new one is whole).
pub struct Recorder {
    path: PathBuf,
    partial: PathBuf,
    out: BufWriter<File>,
    pub sweeps: usize,
}

/// Where a recording is written until it is finished: `FILE.partial` beside it.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".partial");
    PathBuf::from(name)
}

impl Recorder {
    /// Create `FILE.partial` and write the setup.
    pub fn create(path: &Path, setup: &Setup) -> Result<Recorder, RecordError> {
        let partial = partial_path(path);
        let io = |source| RecordError::Io {
            path: partial.clone(),
            source,
        };
        let mut out = BufWriter::new(File::create(&partial).map_err(io)?);
        out.write_all(MAGIC).map_err(io)?;
        out.write_all(&record_bytes(Kind::Setup, setup, &[]))
            .map_err(io)?;
        Ok(Recorder {
            path: path.to_owned(),
            partial,
            out,
            sweeps: 0,
        })
    }

    /// The error of a failed write, saying where the whole sweeps so far are.
    fn failed(&self, source: std::io::Error) -> RecordError {
        RecordError::Format {
            path: self.partial.clone(),
            problem: format!(
                "{source}; the recording stops here: its {} whole sweeps are in {} (replay it; \
                 a sweep cut short at its end is reported and left out)",
                self.sweeps,
                self.partial.display()
            ),
        }
    }

    /// Append a raw sweep message as received.
    pub fn write(&mut self, m: &Message) -> Result<(), RecordError> {
        debug_assert_eq!(m.kind, Kind::Raw);
        let bytes = record_bytes(Kind::Raw, &m.header, &m.payload);
        if let Err(e) = self.out.write_all(&bytes) {
            return Err(self.failed(e));
        }
        self.sweeps += 1;
        Ok(())
    }

    /// Flush and rename `FILE.partial` to `FILE`; the sweeps recorded.
    pub fn finish(mut self) -> Result<usize, RecordError> {
        if let Err(e) = self.out.flush() {
            return Err(self.failed(e));
        }
        std::fs::rename(&self.partial, &self.path).map_err(|source| RecordError::Io {
            path: self.path.clone(),
            source,
        })?;
        Ok(self.sweeps)
    }
}

/// A raw sweep message back into the acquisition's type, with its sweep name.
pub fn raw_sweep(m: &Message) -> Result<(String, RawSweep), WireError> {
    let h: RawHeader = m.header_as()?;
    let m_count = h.delays_ps.len();
    let want = vec![m_count, h.height, h.width];
    let find = |name: &str| {
        h.arrays
            .iter()
            .find(|a| a.name == name)
            .ok_or_else(|| WireError::Array {
                name: name.into(),
                problem: "missing".into(),
            })
    };
    let (diff, sum, sat) = (find("diff")?, find("sum")?, find("saturated")?);
    for a in [diff, sum] {
        if a.shape != want {
            return Err(WireError::Array {
                name: a.name.clone(),
                problem: format!("shape {:?}, the header says {want:?}", a.shape),
            });
        }
    }
    if sat.shape != want[1..] {
        return Err(WireError::Array {
            name: "saturated".into(),
            problem: format!("shape {:?}, expected {:?}", sat.shape, &want[1..]),
        });
    }
    if h.sequences.len() != m_count {
        return Err(WireError::Json(format!(
            "{} sequence lists for {m_count} delays",
            h.sequences.len()
        )));
    }
    check_delays(&h.delays_ps).map_err(WireError::Json)?;
    check_disjoint(&[diff, sum, sat])?;
    Ok((
        h.sweep,
        RawSweep {
            delays: h.delays_ps.iter().map(|&d| DelayPs(d)).collect(),
            width: h.width,
            height: h.height,
            diff: diff.f32s(&m.payload)?,
            sum: sum.f32s(&m.payload)?,
            sequences: h.sequences,
            saturated: sat.slice(&m.payload)?.iter().map(|&b| b != 0).collect(),
            frames_dropped: h.frames_dropped,
            bench: BenchTime {
                first_start_us: 0,
                last_end_us: (h.bench_seconds.max(0.0) * 1e6).round() as u64,
                used: h.raw_frames_used,
                discarded_settle: h.raw_frames_discarded_settle,
                discarded_late: h.raw_frames_discarded_late,
                // Raw sweeps do not carry it: replayed frames leave it out.
                exposure_us: 0,
            },
            completed: None,
        },
    ))
}

/// Recorded delays as a live sweep's are: at least one, on the delayer's 10 ps grid,
/// within its nominal 0-50 ns, no two the same.
fn check_delays(delays_ps: &[u32]) -> Result<(), String> {
    use crate::device::delay::{DEFAULT_MAX_PS, GRID_PS};
    if delays_ps.is_empty() {
        return Err("no delays".into());
    }
    if let Some(d) = delays_ps
        .iter()
        .find(|&&d| d > DEFAULT_MAX_PS || d % GRID_PS != 0)
    {
        return Err(format!(
            "delay {d} ps; allowed: 0 to {DEFAULT_MAX_PS} ps on the {GRID_PS} ps grid"
        ));
    }
    let mut sorted = delays_ps.to_vec();
    sorted.sort_unstable();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return Err(format!(
            "delay {} ps twice; allowed: distinct delays, as a sweep has",
            w[0]
        ));
    }
    Ok(())
}

/// The arrays of one payload lie apart: two that share bytes are a forged or damaged
/// header (each alone may still fit inside the payload).
fn check_disjoint(arrays: &[&wire::ArrayInfo]) -> Result<(), WireError> {
    for (i, a) in arrays.iter().enumerate() {
        for b in &arrays[i + 1..] {
            let (a_end, b_end) = (
                a.offset.saturating_add(a.bytes),
                b.offset.saturating_add(b.bytes),
            );
            if a.offset < b_end && b.offset < a_end {
                return Err(WireError::Array {
                    name: b.name.clone(),
                    problem: format!(
                        "bytes {}..{b_end} overlap `{}` at {}..{a_end}",
                        b.offset, a.name, a.offset
                    ),
                });
            }
        }
    }
    Ok(())
}

/// A reader that counts the bytes through it and their CRC-32.
struct Counted<R> {
    inner: R,
    crc: crc32fast::Hasher,
    offset: u64,
}

impl<R: Read> Read for Counted<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.crc.update(&buf[..n]);
        self.offset += n as u64;
        Ok(n)
    }
}

/// Reads a recording.
pub struct Recording {
    path: PathBuf,
    input: Counted<BufReader<File>>,
    index: usize,
    /// Whether its records carry checksums (a recording made before them does not).
    pub checked: bool,
    pub setup: Setup,
}

/// One record as read: its message, or why not (`Ok(None)` at the end).
type Read1 = Result<Option<(u64, Message)>, RecordError>;

/// A recorded setup's values in the ranges the daemon's config allows: a replay runs them
/// (a threads count of a million would start a million threads).
fn check_setup(s: &Setup) -> Result<(), String> {
    if s.threads > 256 {
        return Err(format!(
            "the setup's threads = {}: allowed: 0 to 256",
            s.threads
        ));
    }
    for (key, p) in [
        ("false_alarm", s.false_alarm),
        ("modulation_false_alarm", s.modulation_false_alarm),
    ] {
        if !(p > 0.0 && p < 1.0) {
            return Err(format!(
                "the setup's {key} = {p}: allowed: above 0 and below 1"
            ));
        }
    }
    for (key, p) in [
        ("mixed_false_alarm", s.mixed_false_alarm),
        ("steady_light_false_alarm", s.steady_light_false_alarm),
        ("ambiguity_false_alarm", s.ambiguity_false_alarm),
        ("multipath_rate", s.multipath_rate),
    ] {
        if let Some(p) = p {
            if !(p > 0.0 && p < 1.0) {
                return Err(format!(
                    "the setup's {key} = {p}: allowed: above 0 and below 1"
                ));
            }
        }
    }
    if let Some([near, far]) = s.surfaces_m {
        if !(near.is_finite() && far.is_finite() && 0.0 <= near && near < far) {
            return Err(format!(
                "the setup's surfaces_m = [{near}, {far}]: allowed: 0 <= near < far"
            ));
        }
    }
    if let Some(n) = s.noise {
        crate::depth::noise::SensorNoise::from(n)
            .check()
            .map_err(|e| format!("the setup's noise model: {e}"))?;
    }
    if !s.depth_offset_m.is_finite() {
        return Err(format!(
            "the setup's depth_offset_m = {}: allowed: a finite offset",
            s.depth_offset_m
        ));
    }
    Ok(())
}

/// Record `index` of `input`: its message, its checksum checked where the recording has
/// them.
fn read_record(
    input: &mut Counted<BufReader<File>>,
    path: &Path,
    index: usize,
    checked: bool,
) -> Read1 {
    let offset = input.offset;
    input.crc = crc32fast::Hasher::new();
    let m = match wire::read_message(input, wire::MAX_PAYLOAD) {
        Ok(Some(m)) => m,
        Ok(None) => return Ok(None),
        Err(source) => {
            return Err(RecordError::Wire {
                path: path.to_owned(),
                index,
                source,
            })
        }
    };
    if !checked {
        return Ok(Some((offset, m)));
    }
    let computed = input.crc.clone().finalize();
    let mut stored = [0u8; 4];
    if let Err(e) = input.read_exact(&mut stored) {
        return Err(RecordError::Format {
            path: path.to_owned(),
            problem: format!("record {index} at byte {offset}: its checksum is cut off ({e})"),
        });
    }
    let stored = u32::from_le_bytes(stored);
    if stored != computed {
        return Err(RecordError::Record {
            path: path.to_owned(),
            index,
            offset,
            problem: format!(
                "checksum {stored:08x}, its bytes give {computed:08x}: damaged since it was \
                 written; skipped"
            ),
        });
    }
    Ok(Some((offset, m)))
}

impl Recording {
    pub fn open(path: &Path) -> Result<Recording, RecordError> {
        let file = File::open(path).map_err(|source| RecordError::Io {
            path: path.to_owned(),
            source,
        })?;
        let mut input = BufReader::new(file);
        let io = |source| RecordError::Io {
            path: path.to_owned(),
            source,
        };
        let checked = input.fill_buf().map_err(io)?.starts_with(MAGIC);
        if checked {
            input.consume(MAGIC.len());
        }
        let mut input = Counted {
            inner: input,
            crc: crc32fast::Hasher::new(),
            offset: if checked { MAGIC.len() as u64 } else { 0 },
        };
        let format = |problem: String| RecordError::Format {
            path: path.to_owned(),
            problem,
        };
        let first = match read_record(&mut input, path, 0, checked) {
            Ok(Some((_, m))) => m,
            Ok(None) => return Err(format("empty file".into())),
            // The setup is the recording's key: without it nothing can be replayed.
            Err(RecordError::Record { problem, .. }) => {
                return Err(format(format!("its setup (record 0): {problem}")))
            }
            Err(e) => return Err(e),
        };
        if first.kind != Kind::Setup {
            return Err(format(format!(
                "starts with a message of kind {}, not the setup (6)",
                first.kind as u8
            )));
        }
        let setup: Setup = first.header_as().map_err(|source| RecordError::Wire {
            path: path.to_owned(),
            index: 0,
            source,
        })?;
        check_setup(&setup).map_err(format)?;
        Ok(Recording {
            path: path.to_owned(),
            input,
            index: 1,
            checked,
            setup,
        })
    }

    /// The next sweep, `None` at the end. A damaged record is an error that
    /// [`RecordError::skippable`] says can be passed over (the next call reads on).
    pub fn next_sweep(&mut self) -> Option<Result<(String, RawSweep), RecordError>> {
        let index = self.index;
        self.index += 1;
        let (offset, m) = match read_record(&mut self.input, &self.path, index, self.checked) {
            Ok(None) => return None,
            Ok(Some(r)) => r,
            Err(e) => return Some(Err(e)),
        };
        let damaged = |problem: String| RecordError::Record {
            path: self.path.clone(),
            index,
            offset,
            problem,
        };
        if m.kind != Kind::Raw {
            return Some(Err(damaged(format!(
                "a message of kind {}, not a raw sweep (5); skipped",
                m.kind as u8
            ))));
        }
        Some(raw_sweep(&m).map_err(|e| damaged(format!("{e}; skipped"))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recording whose setup asks for what no config allows is refused on opening, with
    /// the value and its range.
    #[test]
    fn a_recorded_setup_out_of_range_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let setup = Setup {
            estimator: pptof_protocol::setup::StageEstimator::Ml,
            zero_offset: false,
            reference: vec![[0.0, 0.0]],
            scene_toml: None,
            depth_offset_m: 0.0,
            threads: 1_000_000,
            noise: None,
            false_alarm: 1e-6,
            modulation_false_alarm: 1e-6,
            mixed_false_alarm: None,
            steady_light_false_alarm: None,
            ambiguity_false_alarm: None,
            multipath_rate: None,
            surfaces_m: None,
            mask_runs: None,
            camera_info: None,
            lens: None,
        };
        let path = dir.path().join("r.pptof");
        Recorder::create(&path, &setup).unwrap().finish().unwrap();
        let e = Recording::open(&path).err().unwrap().to_string();
        assert!(e.contains("threads = 1000000: allowed: 0 to 256"), "{e}");
        let negative = Setup {
            threads: 2,
            false_alarm: -1.0,
            ..setup
        };
        Recorder::create(&path, &negative)
            .unwrap()
            .finish()
            .unwrap();
        let e = Recording::open(&path).err().unwrap().to_string();
        assert!(e.contains("false_alarm = -1: allowed: above 0"), "{e}");
    }
}
