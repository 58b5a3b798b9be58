//! `pptof pulsegen`: program or read the threshold generator for lab debugging.

use super::CliError;
use crate::device::prologix::{Prologix, BAUD};
use crate::device::pulsegen::{PulseSettings, Slope, ThresholdGenerator};
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Model {
    Hp8112a,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SlopeArg {
    Positive,
    Negative,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Serial port of the Prologix GPIB-USB controller (e.g. /dev/pptof-gpib).
    #[arg(long, required_unless_present = "manual")]
    port: Option<PathBuf>,
    /// GPIB primary address of the generator (0-30).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u8).range(0..=30))]
    gpib_addr: u8,
    /// A programmable HP 8112A-style generator (the default without --manual).
    #[arg(long, value_enum, conflicts_with = "manual")]
    model: Option<Model>,
    /// A front-panel-only HP 8082A: print the settings for the operator, send nothing.
    #[arg(long)]
    manual: bool,
    #[command(subcommand)]
    action: Action,
}

#[derive(Debug, clap::Subcommand)]
enum Action {
    /// Apply levels, width and slope, and verify them.
    Apply {
        /// High level, V.
        #[arg(long, allow_hyphen_values = true)]
        high: f64,
        /// Low level, V.
        #[arg(long, allow_hyphen_values = true)]
        low: f64,
        /// Pulse width with a unit: 20ns, 1.5us, 2ms.
        #[arg(long)]
        width: String,
        #[arg(long, value_enum, default_value_t = SlopeArg::Positive)]
        slope: SlopeArg,
    },
    /// Print the settings in force.
    Query,
}

/// Seconds from `20ns`, `1.5us`, `2ms`, `0.1s`.
pub fn parse_time(text: &str) -> Result<f64, CliError> {
    let t = text.trim();
    let (num, scale) = [("ns", 1e-9), ("us", 1e-6), ("ms", 1e-3), ("s", 1.0)]
        .iter()
        .find_map(|(u, k)| t.strip_suffix(u).map(|n| (n, *k)))
        .ok_or_else(|| {
            CliError::Input(format!(
                "`{text}`: write a time with a unit: 20ns, 1.5us, 2ms, 0.1s"
            ))
        })?;
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| CliError::Input(format!("`{text}` is not a time")))?;
    Ok(v * scale)
}

pub fn run(a: Args) -> Result<(), CliError> {
    let failed = |e: crate::device::prologix::GpibError| CliError::Failed(e.to_string());
    let settings = match &a.action {
        Action::Apply {
            high,
            low,
            width,
            slope,
        } => {
            let s = PulseSettings {
                high_v: *high,
                low_v: *low,
                width_s: parse_time(width)?,
                slope: match slope {
                    SlopeArg::Positive => Slope::Positive,
                    SlopeArg::Negative => Slope::Negative,
                },
            };
            s.validate().map_err(|e| CliError::Input(e.to_string()))?;
            Some(s)
        }
        Action::Query => None,
    };
    let mut generator = if a.manual {
        ThresholdGenerator::Manual
    } else {
        let port = a
            .port
            .as_ref()
            .expect("clap requires --port without --manual");
        match a.model.unwrap_or(Model::Hp8112a) {
            Model::Hp8112a => ThresholdGenerator::Hp8112a {
                gpib: Prologix::open(port, BAUD).map_err(failed)?,
                addr: a.gpib_addr,
            },
        }
    };
    match settings {
        Some(s) => println!("{}", generator.apply(&s).map_err(failed)?),
        None => match generator.query().map_err(failed)? {
            Some(s) => println!(
                "high {:.2} V, low {:.2} V, width {:.1} ns, slope {:?}",
                s.high_v,
                s.low_v,
                s.width_s * 1e9,
                s.slope
            ),
            None => {
                return Err(CliError::Input(
                    "a front-panel-only generator cannot be queried: read its panel".into(),
                ))
            }
        },
    }
    Ok(())
}
