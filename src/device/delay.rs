//! Delays at the delayer: integer picoseconds on its 10 ps grid.
//!
//! The MPD picosecond delayer sets 0-50 ns in 10 ps steps (docs/hardware.md).
//! Every delay that reaches the estimator is one the delayer can hold, so the paper's
//! off-grid mismatch (section IV-B.3) never arises on the measurement side.

use std::fmt;

/// The delayer's step, picoseconds.
pub const GRID_PS: u32 = 10;
/// The delayer's programmable range, picoseconds (the unit reports its own with `RMD#`).
pub const DEFAULT_MAX_PS: u32 = 50_000;

/// A delay on the delayer's grid, picoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct DelayPs(pub u32);

/// Why a delay was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DelayError {
    #[error("`{0}` is not a delay; write it as a number of ns (12.34 or 12.34ns) or ps (12340ps)")]
    Syntax(String),
    #[error("delay {0} is negative; allowed: 0 ps to {1} ps")]
    Negative(String, u32),
    #[error("delay {ps} ps above the delayer's maximum {max} ps")]
    AboveMaximum { ps: u64, max: u32 },
    #[error("delay {given} is not on the delayer's {GRID_PS} ps grid; nearest: {below} ps or {above} ps")]
    OffGrid {
        given: String,
        below: u64,
        above: u64,
    },
}

impl DelayPs {
    /// Seconds.
    pub fn seconds(self) -> f64 {
        self.0 as f64 * 1e-12
    }

    /// Parse `12.34`, `12.34ns` or `12340ps`, checking range [0, max_ps] and the grid.
    pub fn parse(text: &str, max_ps: u32) -> Result<DelayPs, DelayError> {
        let t = text.trim();
        let (num, scale) = if let Some(v) = t.strip_suffix("ps") {
            (v, 1.0)
        } else if let Some(v) = t.strip_suffix("ns") {
            (v, 1e3)
        } else {
            (t, 1e3)
        };
        let v: f64 = num
            .trim()
            .parse()
            .map_err(|_| DelayError::Syntax(text.to_string()))?;
        if !v.is_finite() {
            return Err(DelayError::Syntax(text.to_string()));
        }
        DelayPs::from_picoseconds(v * scale, text, max_ps)
    }

    /// A delay given in seconds (as `delays.npy` holds them), checked as [`DelayPs::parse`]
    /// checks text: finite, >= 0, on the grid (to rounding), at most `max_ps`.
    pub fn from_seconds(s: f64, max_ps: u32) -> Result<DelayPs, DelayError> {
        let text = format!("{s:e} s");
        if !s.is_finite() {
            return Err(DelayError::Syntax(text));
        }
        DelayPs::from_picoseconds(s * 1e12, &text, max_ps)
    }

    /// The checks shared by [`DelayPs::parse`] and [`DelayPs::from_seconds`]; `text` names
    /// the delay in errors.
    fn from_picoseconds(ps: f64, text: &str, max_ps: u32) -> Result<DelayPs, DelayError> {
        if ps < 0.0 {
            return Err(DelayError::Negative(text.to_string(), max_ps));
        }
        let rounded = ps.round();
        // Decimal input like 12.34 ns is 12340.000000000002 ps in binary: allow that much.
        if (ps - rounded).abs() > 1e-6 * ps.max(1.0)
            || !(rounded as u64).is_multiple_of(GRID_PS as u64)
        {
            let below = (ps / GRID_PS as f64).floor() as u64 * GRID_PS as u64;
            return Err(DelayError::OffGrid {
                given: text.to_string(),
                below,
                above: below + GRID_PS as u64,
            });
        }
        if rounded > max_ps as f64 {
            return Err(DelayError::AboveMaximum {
                ps: rounded as u64,
                max: max_ps,
            });
        }
        Ok(DelayPs(rounded as u32))
    }

    /// Parse a comma-separated list of delays.
    pub fn parse_list(text: &str, max_ps: u32) -> Result<Vec<DelayPs>, DelayError> {
        text.split(',').map(|t| DelayPs::parse(t, max_ps)).collect()
    }
}

impl fmt::Display for DelayPs {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ps", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_ns_and_ps_on_the_grid() {
        assert_eq!(DelayPs::parse("12.34", DEFAULT_MAX_PS), Ok(DelayPs(12_340)));
        assert_eq!(
            DelayPs::parse("12.34ns", DEFAULT_MAX_PS),
            Ok(DelayPs(12_340))
        );
        assert_eq!(
            DelayPs::parse(" 12340ps", DEFAULT_MAX_PS),
            Ok(DelayPs(12_340))
        );
        assert_eq!(DelayPs::parse("0", DEFAULT_MAX_PS), Ok(DelayPs(0)));
        assert_eq!(DelayPs::parse("50ns", DEFAULT_MAX_PS), Ok(DelayPs(50_000)));
        assert_eq!(
            DelayPs::parse_list("0,12.5,25,37.5", DEFAULT_MAX_PS).unwrap(),
            vec![
                DelayPs(0),
                DelayPs(12_500),
                DelayPs(25_000),
                DelayPs(37_500)
            ]
        );
    }

    #[test]
    fn refuses_off_grid_out_of_range_and_garbage() {
        assert_eq!(
            DelayPs::parse("60ns", DEFAULT_MAX_PS)
                .unwrap_err()
                .to_string(),
            "delay 60000 ps above the delayer's maximum 50000 ps"
        );
        let e = DelayPs::parse("12.345", DEFAULT_MAX_PS)
            .unwrap_err()
            .to_string();
        assert!(e.contains("nearest: 12340 ps or 12350 ps"), "{e}");
        assert!(matches!(
            DelayPs::parse("-1", DEFAULT_MAX_PS),
            Err(DelayError::Negative(..))
        ));
        assert!(matches!(
            DelayPs::parse("abc", DEFAULT_MAX_PS),
            Err(DelayError::Syntax(_))
        ));
        assert!(matches!(
            DelayPs::parse("NaN", DEFAULT_MAX_PS),
            Err(DelayError::Syntax(_))
        ));
        assert!(matches!(
            DelayPs::parse("", DEFAULT_MAX_PS),
            Err(DelayError::Syntax(_))
        ));
    }
}
