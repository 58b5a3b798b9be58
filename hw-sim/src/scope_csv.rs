//! Oscilloscope captures (CSV of time and volts) as light sources.
//!
//! Scopes wrap their samples in header blocks of their own:
//! - Tektronix (older TDS/DPO): every line is `label,value,,time,volts`, the first lines
//!   carrying `Record Length`, `Sample Interval`, ... in the first two columns;
//! - Tektronix (newer MDO/MSO, the paper's MDO4104): a block of `key,value` lines, then a
//!   `TIME,CH1` header, then `time,volts[,...]`;
//! - Keysight/Agilent: `x-axis,1` / `second,Volt` lines, then `time,volts`.
//!
//! One rule reads all three: the `csv` crate splits each line on the capture's separator
//! (whichever of `,`, `;` or tab the most lines hold), and the trailing run of non-empty
//! numeric fields of a line is data if it has at least two members; its first member is
//! the time and its second the first channel. Other lines are headers and are skipped.
//! Samples must be strictly increasing in time on a uniform grid (within 1 % of the mean
//! step); anything else is an error naming the line.

use crate::waveform::Waveform;
use std::path::{Path, PathBuf};

/// Why a capture could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CsvError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Fewer than two data lines.
    #[error("{path}: found {found} data lines (time,volts); a capture needs at least 16")]
    TooShort { path: PathBuf, found: usize },
    /// Time does not increase, or the step is not uniform.
    #[error("{path}:{line}: {what}")]
    BadSample {
        path: PathBuf,
        line: usize,
        what: String,
    },
}

/// Relative tolerance on the sample step of a capture.
const STEP_TOLERANCE: f64 = 0.01;
/// Minimum number of samples for a capture to make a source.
const MIN_SAMPLES: usize = 16;

fn numeric(field: &str) -> Option<f64> {
    let v: f64 = field.trim().trim_matches('"').parse().ok()?;
    v.is_finite().then_some(v)
}

/// The separator of a capture: whichever of `,`, `;` and tab the most lines hold (a comma
/// where they tie).
fn separator(text: &str) -> u8 {
    let lines_with = |c: u8| text.lines().filter(|l| l.contains(c as char)).count();
    [b',', b';', b'\t']
        .into_iter()
        .max_by_key(|&c| (lines_with(c), c == b','))
        .unwrap_or(b',')
}

/// Parse CSV text into (line number, time, volts) data rows.
pub fn parse_rows(text: &str) -> Vec<(usize, f64, f64)> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .delimiter(separator(text))
        .from_reader(text.as_bytes());
    let mut rows = Vec::new();
    let mut record = csv::StringRecord::new();
    // The text is UTF-8 and records may have any length, so reading cannot fail.
    while let Ok(true) = reader.read_record(&mut record) {
        let fields: Vec<&str> = record.iter().collect();
        // Drop trailing empty fields, then take the trailing numeric run.
        let mut end = fields.len();
        while end > 0 && fields[end - 1].trim().is_empty() {
            end -= 1;
        }
        let mut start = end;
        while start > 0 && numeric(fields[start - 1]).is_some() {
            start -= 1;
        }
        if end - start >= 2 {
            if let (Some(t), Some(v)) = (numeric(fields[start]), numeric(fields[start + 1])) {
                let line = record.position().map_or(0, |p| p.line() as usize);
                rows.push((line, t, v));
            }
        }
    }
    rows
}

/// Load a capture from `path` and turn it into a unit-mean light waveform.
///
/// The photodiode is taken as DC-coupled and proportional to optical power; if the trace
/// dips below 0 V (an AC-coupled or offset capture), its minimum is taken as no light.
pub fn load(path: &Path) -> Result<Waveform, CsvError> {
    let text = std::fs::read_to_string(path).map_err(|source| CsvError::Io {
        path: path.to_owned(),
        source,
    })?;
    from_text(&text, path)
}

/// As [`load`], from text already read; `path` only names the source in errors.
pub fn from_text(text: &str, path: &Path) -> Result<Waveform, CsvError> {
    let rows = parse_rows(text);
    if rows.len() < MIN_SAMPLES {
        return Err(CsvError::TooShort {
            path: path.to_owned(),
            found: rows.len(),
        });
    }
    let span = rows[rows.len() - 1].1 - rows[0].1;
    let dt = span / (rows.len() - 1) as f64;
    for w in rows.windows(2) {
        let (line, t1) = (w[1].0, w[1].1);
        let step = t1 - w[0].1;
        if step.is_nan() || step <= 0.0 {
            return Err(CsvError::BadSample {
                path: path.to_owned(),
                line,
                what: format!("time {t1} s does not increase (previous {} s)", w[0].1),
            });
        }
        if ((step - dt) / dt).abs() > STEP_TOLERANCE {
            return Err(CsvError::BadSample {
                path: path.to_owned(),
                line,
                what: format!(
                    "sample step {step:e} s differs from the mean step {dt:e} s by more than 1 %; \
                     captures must be uniformly sampled"
                ),
            });
        }
    }
    let min = rows.iter().map(|r| r.2).fold(f64::INFINITY, f64::min);
    let offset = if min < 0.0 { -min } else { 0.0 };
    let mut w = Waveform {
        dt,
        samples: rows.iter().map(|r| r.2 + offset).collect(),
    };
    if !w.normalise() {
        return Err(CsvError::BadSample {
            path: path.to_owned(),
            line: rows[0].0,
            what: "the trace carries no light (all samples equal)".into(),
        });
    }
    Ok(w)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine_rows(n: usize, dt: f64) -> Vec<(f64, f64)> {
        (0..n)
            .map(|i| {
                let t = -1e-6 + i as f64 * dt;
                (t, 0.5 + 0.4 * (t * 2e7).sin())
            })
            .collect()
    }

    #[test]
    fn reads_tektronix_old_style() {
        let mut text = String::new();
        let header = [
            "Record Length,64,",
            "Sample Interval,1e-09,",
            "Trigger Point,0,",
            "Source,CH1,",
            "Vertical Units,V,",
        ];
        for (i, (t, v)) in sine_rows(64, 1e-9).into_iter().enumerate() {
            let h = header.get(i).copied().unwrap_or(",,");
            text.push_str(&format!("{h},{t:e},{v}\n"));
        }
        let w = from_text(&text, Path::new("tek.csv")).unwrap();
        assert_eq!(w.samples.len(), 64);
        assert!((w.dt - 1e-9).abs() < 1e-21);
    }

    #[test]
    fn reads_tektronix_mdo_and_keysight_blocks() {
        let mut mdo = String::from(
            "Model,MDO4104-6\nFirmware Version,3.18\n\nWaveform Type,ANALOG\nPoint Format,Y\n\
             Horizontal Units,s\nSample Interval,2e-10\nRecord Length,64\n\nTIME,CH1,CH2\n",
        );
        let mut keysight = String::from("x-axis,1\nsecond,Volt\n");
        for (t, v) in sine_rows(64, 2e-10) {
            mdo.push_str(&format!("{t:e},{v},0.0\n"));
            keysight.push_str(&format!("{t:e},{v}\n"));
        }
        let a = from_text(&mdo, Path::new("mdo.csv")).unwrap();
        let b = from_text(&keysight, Path::new("ks.csv")).unwrap();
        assert_eq!(a.samples.len(), 64);
        assert_eq!(a, b, "same samples whatever the header");
        assert!((a.mean() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn reads_semicolon_and_tab_separated_captures_alike() {
        let mut comma = String::from("TIME,CH1\n");
        let mut semi = String::from("TIME;CH1\n");
        let mut tab = String::from("TIME\tCH1\n");
        for (t, v) in sine_rows(32, 1e-9) {
            comma.push_str(&format!("{t:e},{v}\n"));
            semi.push_str(&format!("{t:e};{v}\n"));
            tab.push_str(&format!("{t:e}\t{v}\n"));
        }
        let c = from_text(&comma, Path::new("c.csv")).unwrap();
        assert_eq!(c.samples.len(), 32);
        assert_eq!(from_text(&semi, Path::new("s.csv")).unwrap(), c);
        assert_eq!(from_text(&tab, Path::new("t.csv")).unwrap(), c);
    }

    #[test]
    fn rejects_bad_captures_naming_the_line() {
        let e = from_text("TIME,CH1\n0,1\n1e-9,1\n", Path::new("short.csv")).unwrap_err();
        assert!(e.to_string().contains("short.csv") && e.to_string().contains("2 data lines"));
        let mut text = String::from("TIME,CH1\n");
        for i in 0..20 {
            let t = if i == 10 { 9.5e-9 } else { i as f64 * 1e-9 };
            text.push_str(&format!("{t:e},{}\n", i % 3));
        }
        let e = from_text(&text, Path::new("j.csv"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("j.csv:12:"), "{e}");
        let mut text = String::from("TIME,CH1\n");
        for i in 0..20 {
            text.push_str(&format!("{:e},0.0\n", i as f64 * 1e-9));
        }
        let e = from_text(&text, Path::new("flat.csv"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no light"), "{e}");
    }
}
