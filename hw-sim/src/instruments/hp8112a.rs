//! A simulated HP 8112A-style pulse generator (pre-SCPI HP-IB mnemonics), the programmable
//! sibling of the bench's HP 8082A threshold generator (docs/hardware.md).
//!
//! A message holds settings separated by commas: mode `M1`..`M5`, trigger slope
//! `T0`..`T3`, complement `C0`/`C1`, output `D0` (enabled) / `D1` (disabled), and
//! `HIL`, `LOL` (volts), `WID`, `PER`, `DEL`, `LEE`, `TRE` (with `NS` `US` `MS` `S`) and `DTY`
//! (`%`). `I<name>` queries one setting, `CST` all of them, `IERR` the last error. Our
//! choices where the manual is silent: replies end in CR LF; `IERR` answers ` ERR <n>`
//! (0 = none, 1 syntax, 2 out of range, 3 HIL not above LOL), and an error leaves the
//! setting unchanged.

use std::collections::BTreeMap;

/// The generator's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct Hp8112aState {
    pub mode: u8,
    pub slope: u8,
    pub complement: bool,
    pub output_disabled: bool,
    /// HIL, LOL (V); WID, PER, DEL, LEE, TRE (s); DTY (%).
    pub values: BTreeMap<&'static str, f64>,
    pub error: u8,
}

/// Limits (8112A manual): name, low, high, unit.
pub const LIMITS: [(&str, f64, f64, &str); 8] = [
    ("HIL", -7.9, 8.0, "V"),
    ("LOL", -8.0, 7.9, "V"),
    ("WID", 10e-9, 950e-3, "S"),
    ("PER", 20e-9, 950e-3, "S"),
    ("DEL", 75e-9, 950e-3, "S"),
    ("LEE", 6.5e-9, 95e-3, "S"),
    ("TRE", 6.5e-9, 95e-3, "S"),
    ("DTY", 1.0, 99.0, "%"),
];

impl Default for Hp8112aState {
    fn default() -> Self {
        let values = [
            ("HIL", 1.0),
            ("LOL", 0.0),
            ("WID", 100e-6),
            ("PER", 1e-3),
            ("DEL", 75e-9),
            ("LEE", 10e-9),
            ("TRE", 10e-9),
            ("DTY", 50.0),
        ]
        .into_iter()
        .collect();
        Hp8112aState {
            mode: 1,
            slope: 1,
            complement: false,
            output_disabled: true,
            values,
            error: 0,
        }
    }
}

/// Format a time with the largest unit that keeps it at least 1, 3 significant digits.
fn time_text(s: f64) -> String {
    let (v, u) = if s >= 1.0 {
        (s, "S")
    } else if s >= 1e-3 {
        (s * 1e3, "MS")
    } else if s >= 1e-6 {
        (s * 1e6, "US")
    } else {
        (s * 1e9, "NS")
    };
    format!("{v:.3} {u}")
}

impl Hp8112aState {
    /// One setting as the generator reports it, e.g. `HIL +1.80 V`, `WID 20.000 NS`.
    pub fn report(&self, name: &str) -> Option<String> {
        let v = *self.values.get(name)?;
        Some(match name {
            "HIL" | "LOL" => format!("{name} {v:+.2} V"),
            "DTY" => format!("{name} {v:.0}%"),
            _ => format!("{name} {}", time_text(v)),
        })
    }

    /// The `CST` string: every setting.
    pub fn cst(&self) -> String {
        let mut s = format!(
            " M{},T{},C{},D{}",
            self.mode, self.slope, self.complement as u8, self.output_disabled as u8
        );
        for (name, ..) in LIMITS {
            s.push(',');
            s.push_str(&self.report(name).expect("known"));
        }
        s.push(',');
        s
    }

    /// Handle one message; the reply (without line end) if it was a query.
    pub fn message(&mut self, msg: &str) -> Option<String> {
        let msg = msg.trim();
        if msg == "CST" {
            return Some(self.cst());
        }
        if msg == "IERR" {
            let e = self.error;
            self.error = 0;
            return Some(format!(" ERR {e}"));
        }
        if let Some(name) = msg.strip_prefix('I') {
            return match self.report(name) {
                Some(r) => Some(format!(" {r}")),
                None => {
                    self.error = 1;
                    None
                }
            };
        }
        for part in msg.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            if let Err(code) = self.setting(part) {
                self.error = code;
            }
        }
        None
    }

    fn setting(&mut self, part: &str) -> Result<(), u8> {
        let compact: String = part.chars().filter(|c| !c.is_whitespace()).collect();
        let flag = |s: &str, max: u8| s.parse::<u8>().ok().filter(|&v| v <= max).ok_or(1u8);
        match compact.get(..1) {
            Some("M") if compact.len() == 2 => {
                let v = flag(&compact[1..], 5)?;
                if v == 0 {
                    return Err(1);
                }
                self.mode = v;
                return Ok(());
            }
            Some("T") if compact.len() == 2 => {
                self.slope = flag(&compact[1..], 3)?;
                return Ok(());
            }
            Some("C") if compact.len() == 2 => {
                self.complement = flag(&compact[1..], 1)? == 1;
                return Ok(());
            }
            Some("D") if compact.len() == 2 => {
                self.output_disabled = flag(&compact[1..], 1)? == 1;
                return Ok(());
            }
            _ => {}
        }
        let name = compact.get(..3).ok_or(1u8)?;
        let &(name, lo, hi, unit) = LIMITS.iter().find(|l| l.0 == name).ok_or(1u8)?;
        let rest = &compact[3..];
        let split = rest
            .find(|c: char| c.is_ascii_alphabetic() || c == '%')
            .unwrap_or(rest.len());
        let (num, suffix) = rest.split_at(split);
        let mut v: f64 = num.parse().map_err(|_| 1u8)?;
        let scale = match (unit, suffix) {
            ("V", "V" | "") | ("%", "%" | "") => 1.0,
            ("S", "NS") => 1e-9,
            ("S", "US") => 1e-6,
            ("S", "MS") => 1e-3,
            ("S", "S") => 1.0,
            _ => return Err(1),
        };
        v *= scale;
        if !(lo..=hi).contains(&v) {
            return Err(2);
        }
        let (hil, lol) = (self.values["HIL"], self.values["LOL"]);
        if (name == "HIL" && v <= lol) || (name == "LOL" && v >= hil) {
            return Err(3);
        }
        self.values.insert(name, v);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_queries_and_errors() {
        let mut g = Hp8112aState::default();
        assert_eq!(g.message("M2,T1,LOL 0 V,HIL 1.8 V,WID 20 NS,D0"), None);
        assert_eq!(g.message("IHIL").as_deref(), Some(" HIL +1.80 V"));
        assert_eq!(g.message("IWID").as_deref(), Some(" WID 20.000 NS"));
        assert_eq!(g.message("IERR").as_deref(), Some(" ERR 0"));
        assert!(g
            .cst()
            .starts_with(" M2,T1,C0,D0,HIL +1.80 V,LOL +0.00 V,WID 20.000 NS,"));
        g.message("HIL 9 V");
        assert_eq!(g.message("IERR").as_deref(), Some(" ERR 2"));
        assert_eq!(g.values["HIL"], 1.8, "unchanged after an error");
        g.message("LOL 2 V");
        assert_eq!(g.message("IERR").as_deref(), Some(" ERR 3"));
        g.message("WID 5");
        assert_eq!(g.message("IERR").as_deref(), Some(" ERR 1"));
        g.message("XYZ 1");
        assert_eq!(g.message("IERR").as_deref(), Some(" ERR 1"));
    }
}
