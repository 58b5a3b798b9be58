//! The threshold generator: an HP 8112A-style generator behind a Prologix controller, or a
//! front-panel-only HP 8082A in manual mode (the settings are reported to the operator and
//! nothing is sent).
//!
//! Settings are applied in one message (`M2,T1,D0,HIL +1.80 V,LOL +0.00 V,WID 20.0 NS`:
//! triggered mode on the chosen slope, output on), then checked: `IERR` must be 0 and `CST`
//! must report what was sent.

use super::prologix::{GpibError, Prologix};

/// The generator's limits (8112A manual), volts and seconds.
pub const HIGH_RANGE_V: (f64, f64) = (-7.9, 8.0);
pub const LOW_RANGE_V: (f64, f64) = (-8.0, 7.9);
pub const MIN_WIDTH_S: f64 = 10e-9;
pub const MAX_WIDTH_S: f64 = 950e-3;

/// Which edge of the RPD signal triggers the pulse.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slope {
    Positive,
    Negative,
}

/// What the threshold generator should output (the PMD board wants 0 V / 1.8 V).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PulseSettings {
    pub high_v: f64,
    pub low_v: f64,
    pub width_s: f64,
    pub slope: Slope,
}

impl PulseSettings {
    /// Check against the generator's limits before anything is sent.
    pub fn validate(&self) -> Result<(), GpibError> {
        let bad = |setting, value: f64, range| GpibError::OutOfRange {
            setting,
            value: format!("{value}"),
            range,
        };
        if !(self.high_v.is_finite() && (HIGH_RANGE_V.0..=HIGH_RANGE_V.1).contains(&self.high_v)) {
            return Err(bad("high level", self.high_v, "-7.9..8 V"));
        }
        if !(self.low_v.is_finite() && (LOW_RANGE_V.0..=LOW_RANGE_V.1).contains(&self.low_v)) {
            return Err(bad("low level", self.low_v, "-8..7.9 V"));
        }
        if self.low_v >= self.high_v {
            return Err(bad("low level", self.low_v, "below the high level"));
        }
        if !(self.width_s.is_finite() && (MIN_WIDTH_S..=MAX_WIDTH_S).contains(&self.width_s)) {
            return Err(bad("width", self.width_s, "10 ns..950 ms"));
        }
        Ok(())
    }

    /// The settings as one 8112A message.
    pub fn message(&self) -> String {
        let slope = match self.slope {
            Slope::Positive => 1,
            Slope::Negative => 2,
        };
        format!(
            "M2,T{slope},D0,HIL {:+.2} V,LOL {:+.2} V,WID {:.1} NS",
            self.high_v,
            self.low_v,
            self.width_s * 1e9
        )
    }

    /// What the operator of a front-panel-only generator is asked to set.
    pub fn for_operator(&self) -> String {
        format!(
            "set the threshold generator by hand: triggered mode, {} slope, high {:.2} V, low {:.2} V, width {:.1} ns",
            match self.slope {
                Slope::Positive => "positive",
                Slope::Negative => "negative",
            },
            self.high_v,
            self.low_v,
            self.width_s * 1e9
        )
    }
}

/// The settings a `CST` string reports, if it has them all and every item is well formed
/// (a corrupted byte anywhere makes it `None`).
pub fn parse_cst(cst: &str) -> Option<PulseSettings> {
    let mut s = PulseSettings {
        high_v: f64::NAN,
        low_v: f64::NAN,
        width_s: f64::NAN,
        slope: Slope::Positive,
    };
    for part in cst.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (name, rest) = part.split_at(part.find(' ').unwrap_or(part.len()));
        let rest = rest.trim();
        let flag = |max: u8| name.len() == 2 && name[1..].parse::<u8>().is_ok_and(|v| v <= max);
        let with_unit = |units: &[(&str, f64)]| -> Option<f64> {
            let at = rest.find(|c: char| c.is_ascii_alphabetic() || c == '%' || c == '#')?;
            let (num, unit) = rest.split_at(at);
            let scale = units.iter().find(|u| u.0 == unit.trim())?.1;
            Some(num.trim().parse::<f64>().ok()? * scale)
        };
        let times = [("NS", 1e-9), ("US", 1e-6), ("MS", 1e-3), ("S", 1.0)];
        match name.get(..1).unwrap_or("") {
            "M" | "C" | "D" | "L" | "W" if name.len() == 2 && flag(9) => {}
            "T" if flag(3) => {
                s.slope = if name == "T2" {
                    Slope::Negative
                } else {
                    Slope::Positive
                };
            }
            _ => match name {
                "HIL" => s.high_v = with_unit(&[("V", 1.0)])?,
                "LOL" => s.low_v = with_unit(&[("V", 1.0)])?,
                "WID" => s.width_s = with_unit(&times)?,
                "PER" | "DEL" | "DBL" | "LEE" | "TRE" => {
                    with_unit(&times)?;
                }
                "DTY" => {
                    with_unit(&[("%", 1.0)])?;
                }
                "CT0" | "CT1" | "SM0" | "SM1" | "BUR" => {}
                _ => return None,
            },
        }
    }
    (s.high_v.is_finite() && s.low_v.is_finite() && s.width_s.is_finite()).then_some(s)
}

/// The meaning of the generator's error numbers (our simulator's; docs/gpib-protocol.md).
pub fn error_meaning(code: u8) -> &'static str {
    match code {
        1 => "syntax",
        2 => "value out of range",
        3 => "high level not above low level",
        _ => "undocumented error",
    }
}

/// A threshold generator.
pub enum ThresholdGenerator {
    /// An HP 8112A-style generator at a GPIB address.
    Hp8112a { gpib: Prologix, addr: u8 },
    /// A front-panel-only HP 8082A: nothing is sent.
    Manual,
}

impl ThresholdGenerator {
    /// Apply `s`; returns a note for the log (what was sent, or what the operator must set).
    pub fn apply(&mut self, s: &PulseSettings) -> Result<String, GpibError> {
        s.validate()?;
        match self {
            ThresholdGenerator::Manual => Ok(s.for_operator()),
            ThresholdGenerator::Hp8112a { gpib, addr } => {
                let msg = s.message();
                gpib.write(*addr, &msg)?;
                let err = gpib.query(*addr, "IERR")?;
                let code: u8 = err
                    .trim()
                    .trim_start_matches("ERR")
                    .trim()
                    .parse()
                    .map_err(|_| GpibError::Garbled {
                        addr: *addr,
                        message: "IERR".into(),
                        text: err.clone(),
                    })?;
                if code != 0 {
                    return Err(GpibError::Instrument {
                        code,
                        meaning: error_meaning(code),
                        message: msg,
                    });
                }
                let cst = gpib.query(*addr, "CST")?;
                let held = parse_cst(&cst).ok_or(GpibError::Garbled {
                    addr: *addr,
                    message: "CST".into(),
                    text: cst,
                })?;
                let close = |a: f64, b: f64, tol: f64| (a - b).abs() <= tol;
                for (setting, wanted, got, tol) in [
                    ("HIL", s.high_v, held.high_v, 0.006),
                    ("LOL", s.low_v, held.low_v, 0.006),
                    ("WID", s.width_s, held.width_s, 1e-3 * s.width_s),
                ] {
                    if !close(wanted, got, tol) {
                        return Err(GpibError::Verify {
                            setting,
                            wanted: format!("{wanted}"),
                            got: format!("{got}"),
                        });
                    }
                }
                if held.slope != s.slope {
                    return Err(GpibError::Verify {
                        setting: "slope",
                        wanted: format!("{:?}", s.slope),
                        got: format!("{:?}", held.slope),
                    });
                }
                Ok(format!("sent `{msg}` to GPIB address {addr}; verified"))
            }
        }
    }

    /// The settings in force (`CST`), or `None` for a manual generator.
    pub fn query(&mut self) -> Result<Option<PulseSettings>, GpibError> {
        match self {
            ThresholdGenerator::Manual => Ok(None),
            ThresholdGenerator::Hp8112a { gpib, addr } => {
                let cst = gpib.query(*addr, "CST")?;
                parse_cst(&cst).map(Some).ok_or(GpibError::Garbled {
                    addr: *addr,
                    message: "CST".into(),
                    text: cst,
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn message_and_cst_round_trip() {
        let s = PulseSettings {
            high_v: 1.8,
            low_v: 0.0,
            width_s: 20e-9,
            slope: Slope::Positive,
        };
        assert_eq!(s.message(), "M2,T1,D0,HIL +1.80 V,LOL +0.00 V,WID 20.0 NS");
        let cst = " M2,T1,C0,D0,HIL +1.80 V,LOL +0.00 V,WID 20.000 NS,PER 1.000 MS,";
        assert_eq!(parse_cst(cst), Some(s));
        assert_eq!(parse_cst(" M1,T1,HIL +1.80 V"), None);
        // The manual's example string parses; any corrupted item does not.
        let manual = " M1,CT0,T1,W2,SM0,L0,C0,D1,BUR 0001 #,PER 1.00 MS,DBL 200 US,DEL 65.0 NS,DTY 50%,WID 100 US,LEE 10.0 NS,TRE 10.0 NS,HIL +1.00 V,LOL +0.00 V,";
        let m = parse_cst(manual).unwrap();
        assert_eq!(m.high_v, 1.0);
        assert!((m.width_s - 100e-6).abs() < 1e-18);
        for k in 1..cst.len() - 1 {
            let mut b = cst.as_bytes().to_vec();
            if b[k] == b' ' || b[k] == b',' {
                continue;
            }
            b[k] ^= 0x21;
            if b[k].is_ascii_whitespace() {
                continue; // a '+' turned into a line feed ends the reply early on the wire
            }
            let text = String::from_utf8_lossy(&b).to_string();
            assert_ne!(
                parse_cst(&text),
                Some(s),
                "corruption at {k} went unnoticed: {text}"
            );
        }
    }

    #[test]
    fn limits_are_checked_before_sending() {
        let ok = PulseSettings {
            high_v: 1.8,
            low_v: 0.0,
            width_s: 20e-9,
            slope: Slope::Negative,
        };
        assert!(ok.validate().is_ok());
        for bad in [
            PulseSettings { high_v: 9.0, ..ok },
            PulseSettings { low_v: 2.0, ..ok },
            PulseSettings {
                width_s: 5e-9,
                ..ok
            },
            PulseSettings {
                high_v: f64::NAN,
                ..ok
            },
        ] {
            assert_eq!(
                bad.validate().unwrap_err().kind(),
                super::super::prologix::ErrorKind::OutOfRange
            );
        }
    }
}
