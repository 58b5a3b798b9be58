//! Recordings of raw sweeps (`pptof record`, `pptof replay`): a file is the daemon's own
//! messages back to back (docs/socket-protocol.md): one `Setup` (the depth stage: estimator,
//! reference curve, bench geometry), then one `Raw` per sweep (tagged with its acknowledged
//! delays, board sequence numbers and the threshold in force). A replay runs them through
//! the same depth stage as the daemon (crate::stage).

use crate::acquisition::{BenchTime, RawSweep};
use crate::device::delay::DelayPs;
use crate::socket::wire::{self, Kind, Message, RawHeader, WireError};
use crate::stage::Setup;
use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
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
        out.write_all(&wire::encode(Kind::Setup, setup, &[]))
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
        let bytes = wire::encode(Kind::Raw, &m.header, &m.payload);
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
            },
            completed: None,
        },
    ))
}

/// Reads a recording.
pub struct Recording {
    path: PathBuf,
    input: BufReader<File>,
    index: usize,
    pub setup: Setup,
}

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
    if let Some(p) = s.mixed_false_alarm {
        if !(p > 0.0 && p < 1.0) {
            return Err(format!(
                "the setup's mixed_false_alarm = {p}: allowed: above 0 and below 1"
            ));
        }
    }
    if let Some(n) = &s.noise {
        n.check()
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

impl Recording {
    pub fn open(path: &Path) -> Result<Recording, RecordError> {
        let file = File::open(path).map_err(|source| RecordError::Io {
            path: path.to_owned(),
            source,
        })?;
        let mut input = BufReader::new(file);
        let wire_err = |index, source| RecordError::Wire {
            path: path.to_owned(),
            index,
            source,
        };
        let first = wire::read_message(&mut input, wire::MAX_PAYLOAD)
            .map_err(|e| wire_err(0, e))?
            .ok_or_else(|| RecordError::Format {
                path: path.to_owned(),
                problem: "empty file".into(),
            })?;
        if first.kind != Kind::Setup {
            return Err(RecordError::Format {
                path: path.to_owned(),
                problem: format!(
                    "starts with a message of kind {}, not the setup (6)",
                    first.kind as u8
                ),
            });
        }
        let setup: Setup = first.header_as().map_err(|e| wire_err(0, e))?;
        check_setup(&setup).map_err(|problem| RecordError::Format {
            path: path.to_owned(),
            problem,
        })?;
        Ok(Recording {
            path: path.to_owned(),
            input,
            index: 1,
            setup,
        })
    }

    /// The next sweep, `None` at the end.
    pub fn next_sweep(&mut self) -> Option<Result<(String, RawSweep), RecordError>> {
        let index = self.index;
        self.index += 1;
        let wire_err = |source| RecordError::Wire {
            path: self.path.clone(),
            index,
            source,
        };
        match wire::read_message(&mut self.input, wire::MAX_PAYLOAD) {
            Ok(None) => None,
            Ok(Some(m)) if m.kind == Kind::Raw => Some(raw_sweep(&m).map_err(wire_err)),
            Ok(Some(m)) => Some(Err(RecordError::Format {
                path: self.path.clone(),
                problem: format!(
                    "message {index} is of kind {}, not a raw sweep (5)",
                    m.kind as u8
                ),
            })),
            Err(e) => Some(Err(wire_err(e))),
        }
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
            estimator: crate::stage::StageEstimator::Ml,
            zero_offset: false,
            reference: vec![[0.0, 0.0]],
            scene_toml: None,
            depth_offset_m: 0.0,
            threads: 1_000_000,
            noise: None,
            false_alarm: 1e-6,
            modulation_false_alarm: 1e-6,
            mixed_false_alarm: None,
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
