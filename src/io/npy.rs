//! NPY files (numpy's own array format, version 1.0 written, 1.0-3.0 read).
//!
//! Arrays are what researchers load in one line (`numpy.load`), so every array the tools
//! exchange is an NPY file: little-endian, C order. See the format description in numpy's
//! `numpy.lib.format`: magic `\x93NUMPY`, version, header length, a Python-dict header
//! padded with spaces to a multiple of 64 bytes and ending in `\n`, then the raw data.
//!
//! Written here rather than taken from the `npyz` crate, for two measured reasons. npyz
//! 0.8.4 writes a shape as `(3, 4, )` where `np.save` writes `(3, 4)` and `(5,)`, so its
//! files are not byte for byte numpy's (`header_is_aligned_and_numpy_shaped` checks ours
//! are). And it parses the header through `py_literal`, which brings the pest parser
//! generator, num-bigint and a C build (psm): npyz and its dependencies alone took
//! 34.5 s (55.6 s of CPU) to build in release on this 2-core machine, a quarter of the
//! whole project's clean build (131 s), where this module costs a few hundred lines.

use std::io::Write;
use std::path::{Path, PathBuf};

/// Why an NPY file could not be written or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NpyError {
    #[error("cannot {action} {path}: {source}")]
    Io {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {what}")]
    Format { path: PathBuf, what: String },
}

/// Element types the tools exchange.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    F32,
    F64,
    U8,
    U16,
}

impl Dtype {
    fn descr(self) -> &'static str {
        match self {
            Dtype::F32 => "<f4",
            Dtype::F64 => "<f8",
            Dtype::U8 => "|u1",
            Dtype::U16 => "<u2",
        }
    }

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            Dtype::F32 => 4,
            Dtype::F64 => 8,
            Dtype::U8 => 1,
            Dtype::U16 => 2,
        }
    }

    /// numpy's name for it, for messages.
    pub fn name(self) -> &'static str {
        match self {
            Dtype::F32 => "float32",
            Dtype::F64 => "float64",
            Dtype::U8 => "uint8",
            Dtype::U16 => "uint16",
        }
    }
}

/// The header for an array of `dtype` and `shape`, padded per format 1.0.
fn header(dtype: Dtype, shape: &[usize]) -> Vec<u8> {
    let dims = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut dict = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {dims}, }}",
        dtype.descr()
    );
    // magic (6) + version (2) + length (2) + dict + '\n' is a multiple of 64.
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    dict.push('\n');
    let mut out = Vec::with_capacity(10 + dict.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

fn write_bytes(path: &Path, dtype: Dtype, shape: &[usize], data: &[u8]) -> Result<(), NpyError> {
    let io = |source| NpyError::Io {
        action: "write",
        path: path.to_owned(),
        source,
    };
    let expected: usize = shape.iter().product::<usize>() * dtype.size();
    assert_eq!(
        expected,
        data.len(),
        "shape {shape:?} does not match the data"
    );
    // Written beside the target and renamed over it once whole, so a full disk or a
    // file-size limit leaves the old file (or none), never a truncated array.
    crate::io::whole::write_whole(path, |f| {
        f.write_all(&header(dtype, shape))?;
        f.write_all(data)
    })
    .map_err(io)
}

/// Write `data` (row-major) as a float64 array of `shape`.
pub fn write_f64(path: &Path, shape: &[usize], data: &[f64]) -> Result<(), NpyError> {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    write_bytes(path, Dtype::F64, shape, &bytes)
}

/// Write `data` (row-major) as a float32 array of `shape`.
pub fn write_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<(), NpyError> {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    write_bytes(path, Dtype::F32, shape, &bytes)
}

/// Write `data` (row-major) as a uint8 array of `shape`.
pub fn write_u8(path: &Path, shape: &[usize], data: &[u8]) -> Result<(), NpyError> {
    write_bytes(path, Dtype::U8, shape, data)
}

/// An array read from an NPY file, converted to f64.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    /// The element type stored in the file.
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

/// Value of `key` in a numpy header dict, as raw text up to the next top-level comma.
fn dict_value<'a>(dict: &'a str, key: &str) -> Option<&'a str> {
    let pat = format!("'{key}':");
    let start = dict.find(&pat)? + pat.len();
    let rest = dict[start..].trim_start();
    if rest.starts_with('(') {
        let end = rest.find(')')?;
        return Some(&rest[..=end]);
    }
    let end = rest.find([',', '}']).unwrap_or(rest.len());
    Some(rest[..end].trim())
}

/// Read a float32, float64, uint8 or uint16 array (either byte order), C order only.
pub fn read(path: &Path) -> Result<Array, NpyError> {
    let bytes = std::fs::read(path).map_err(|source| NpyError::Io {
        action: "read",
        path: path.to_owned(),
        source,
    })?;
    parse(&bytes, path)
}

/// Parse NPY bytes; `path` names them in errors.
pub fn parse(bytes: &[u8], path: &Path) -> Result<Array, NpyError> {
    let bad = |what: String| NpyError::Format {
        path: path.to_owned(),
        what,
    };
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("not an NPY file (no \\x93NUMPY magic)".into()));
    }
    let (hlen, hstart) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(bad(format!("unsupported NPY version {v}"))),
    };
    let dict = bytes
        .get(hstart..hstart + hlen)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad("truncated or non-text header".into()))?;
    let descr = dict_value(dict, "descr")
        .ok_or_else(|| bad("header has no 'descr'".into()))?
        .trim_matches(|c| c == '\'' || c == '"');
    let (dtype, big) = match descr {
        "<f4" | "=f4" => (Dtype::F32, false),
        ">f4" => (Dtype::F32, true),
        "<f8" | "=f8" => (Dtype::F64, false),
        ">f8" => (Dtype::F64, true),
        "|u1" | "<u1" | ">u1" => (Dtype::U8, false),
        "<u2" => (Dtype::U16, false),
        ">u2" => (Dtype::U16, true),
        other => {
            return Err(bad(format!(
                "dtype {other} is not supported; allowed: float32, float64, uint8, uint16"
            )))
        }
    };
    if dict_value(dict, "fortran_order") != Some("False") {
        return Err(bad(
            "Fortran-ordered arrays are not supported; save with C order".into(),
        ));
    }
    let shape_text =
        dict_value(dict, "shape").ok_or_else(|| bad("header has no 'shape'".into()))?;
    let shape: Vec<usize> = shape_text
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.trim_end_matches('L').parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad(format!("malformed shape {shape_text}")))?;
    let count = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| bad(format!("shape {shape_text} overflows")))?;
    let body = &bytes[hstart + hlen..];
    let need = count
        .checked_mul(dtype.size())
        .ok_or_else(|| bad(format!("shape {shape_text} overflows")))?;
    if body.len() != need {
        return Err(bad(format!(
            "shape {shape_text} of {} needs {need} bytes of data, the file has {}",
            dtype.name(),
            body.len()
        )));
    }
    let data = body
        .chunks_exact(dtype.size())
        .map(|c| match (dtype, big) {
            (Dtype::F32, false) => f32::from_le_bytes(c.try_into().unwrap()) as f64,
            (Dtype::F32, true) => f32::from_be_bytes(c.try_into().unwrap()) as f64,
            (Dtype::F64, false) => f64::from_le_bytes(c.try_into().unwrap()),
            (Dtype::F64, true) => f64::from_be_bytes(c.try_into().unwrap()),
            (Dtype::U8, _) => c[0] as f64,
            (Dtype::U16, false) => u16::from_le_bytes(c.try_into().unwrap()) as f64,
            (Dtype::U16, true) => u16::from_be_bytes(c.try_into().unwrap()) as f64,
        })
        .collect();
    Ok(Array { dtype, shape, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_aligned_and_numpy_shaped() {
        for shape in [vec![4], vec![240, 640], vec![16, 240, 640]] {
            let h = header(Dtype::F32, &shape);
            assert_eq!(h.len() % 64, 0);
            assert_eq!(*h.last().unwrap(), b'\n');
        }
        let h = String::from_utf8_lossy(&header(Dtype::F64, &[3])[10..]).to_string();
        assert!(h.starts_with("{'descr': '<f8', 'fortran_order': False, 'shape': (3,), }"));
    }

    #[test]
    fn a_write_that_fails_leaves_the_old_file_and_no_partial_one() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        write_f64(&p, &[2], &[1.0, 2.0]).unwrap();
        // A folder where the partial file would go makes the write fail part way.
        std::fs::create_dir(crate::io::whole::partial_path(&p)).unwrap();
        let e = write_f64(&p, &[3], &[7.0, 8.0, 9.0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot write"), "{e}");
        assert_eq!(read(&p).unwrap().data, vec![1.0, 2.0]);
        std::fs::remove_dir(crate::io::whole::partial_path(&p)).unwrap();
        write_f64(&p, &[3], &[7.0, 8.0, 9.0]).unwrap();
        assert_eq!(read(&p).unwrap().data, vec![7.0, 8.0, 9.0]);
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "only a.npy: {names:?}");
    }

    #[test]
    fn round_trip_every_written_type() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        let data: Vec<f64> = (0..24).map(|i| i as f64 * 0.5 - 3.0).collect();
        write_f64(&p, &[2, 3, 4], &data).unwrap();
        let a = read(&p).unwrap();
        assert_eq!(
            (a.dtype, a.shape.clone(), a.data.clone()),
            (Dtype::F64, vec![2, 3, 4], data.clone())
        );
        let f: Vec<f32> = data.iter().map(|&v| v as f32).collect();
        write_f32(&p, &[24], &f).unwrap();
        assert_eq!(read(&p).unwrap().data, data);
        write_u8(&p, &[2, 2], &[0, 1, 254, 255]).unwrap();
        assert_eq!(read(&p).unwrap().data, vec![0.0, 1.0, 254.0, 255.0]);
    }

    #[test]
    fn reads_what_numpy_writes_in_both_byte_orders() {
        // np.save of np.array([1.5, -2.0], dtype='>f8'), header as numpy writes it.
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        let mut dict = "{'descr': '>f8', 'fortran_order': False, 'shape': (2,), }".to_string();
        while !(10 + dict.len() + 1).is_multiple_of(64) {
            dict.push(' ');
        }
        dict.push('\n');
        bytes.extend_from_slice(&(dict.len() as u16).to_le_bytes());
        bytes.extend_from_slice(dict.as_bytes());
        bytes.extend_from_slice(&1.5f64.to_be_bytes());
        bytes.extend_from_slice(&(-2.0f64).to_be_bytes());
        assert_eq!(
            parse(&bytes, Path::new("b.npy")).unwrap().data,
            vec![1.5, -2.0]
        );
    }

    #[test]
    fn garbage_is_a_clear_error_not_a_panic() {
        let p = Path::new("g.npy");
        assert!(parse(b"hello", p)
            .unwrap_err()
            .to_string()
            .contains("not an NPY file"));
        let mut good = header(Dtype::F64, &[4]);
        good.extend_from_slice(&[0u8; 16]);
        let e = parse(&good, p).unwrap_err().to_string();
        assert!(e.contains("needs 32 bytes") && e.contains("has 16"), "{e}");
        let mut c = header(Dtype::F64, &[1]);
        let text = String::from_utf8(c[10..].to_vec())
            .unwrap()
            .replace("<f8", "<c8");
        c.truncate(10);
        c.extend_from_slice(text.as_bytes());
        assert!(parse(&c, p)
            .unwrap_err()
            .to_string()
            .contains("not supported"));
        // Every truncation of a valid file is rejected cleanly.
        let mut full = header(Dtype::F32, &[2, 2]);
        full.extend_from_slice(&[0u8; 16]);
        for cut in 0..full.len() {
            assert!(parse(&full[..cut], p).is_err());
        }
        assert!(parse(&full, p).is_ok());
    }
}
