//! Figs 11-12: the OpenVLC link. Link-budget SNR against distance (eqs. 1-4 with the PD's
//! noise), the bit error rate of Manchester OOK, throughput against distance, and an eye
//! diagram of the simulated waveform at 1 m.
//!
//! The paper writes BER = Q_f(sqrt SNR) with Q_f = erfc(SNR / sqrt 2), which mixes the SNR
//! with its square root and drops the 1/2; we use the standard Q-function,
//! Q(x) = erfc(x / sqrt 2) / 2, with BER = Q(sqrt SNR) for on-off keying at electrical SNR.

use super::output::{line_plot, num, Csv, OutputError, Series};
use super::Size;
use hw_sim::channel::LosLink;
use hw_sim::openvlc::OpenVlc;
use hw_sim::rng::Rng;
use std::path::Path;

/// Columns of `link.csv`.
pub const COLUMNS: [&str; 5] = [
    "distance_m",
    "received_w",
    "snr_db",
    "ber",
    "throughput_bps",
];

/// Transmit power (Table I), W.
const P_T: f64 = 3e-3;
/// Thorlabs PDA10A: responsivity 0.5 A/W (Table I), noise-equivalent power 25 pW/sqrt(Hz)
/// (our figure for its class), bandwidth taken as the 1 MHz OpenVLC signal.
const RESPONSIVITY: f64 = 0.5;
const NEP_W_PER_RTHZ: f64 = 25e-12;
const BANDWIDTH_HZ: f64 = 1e6;
/// OpenVLC's net throughput (the paper: 400 kbps) and its frame length, bits.
const RATE_BPS: f64 = 400e3;
const FRAME_BITS: f64 = 1024.0;

/// erfc by the complementary error function's continued-fraction-free approximation of
/// W. J. Cody (relative error below 1.2e-7), enough for a BER curve.
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// The standard Q-function.
pub fn q(x: f64) -> f64 {
    0.5 * erfc(x / std::f64::consts::SQRT_2)
}

pub fn run(out: &Path, size: Size, seed: u64) -> Result<String, OutputError> {
    // A collimated lamp for the link (a 10 degree beam) and the PD's 0.8 mm aperture.
    let link = LosLink {
        divergence_rad: 10f64.to_radians(),
        aperture_m: 0.8e-3,
        system_loss: 1.0,
    };
    let mut csv = Csv::new(&COLUMNS);
    let (mut snr_pts, mut ber_pts, mut thr_pts) = (Vec::new(), Vec::new(), Vec::new());
    let noise_w = NEP_W_PER_RTHZ * BANDWIDTH_HZ.sqrt();
    for k in 1..=40 {
        let d = 0.1 * k as f64;
        let pr = P_T * link.eta(d);
        let snr = (RESPONSIVITY * pr / (RESPONSIVITY * noise_w)).powi(2);
        let ber = q(snr.sqrt());
        let thr = RATE_BPS * (1.0 - ber).powf(FRAME_BITS);
        csv.push(vec![
            num(d),
            num(pr),
            num(10.0 * snr.log10()),
            num(ber),
            num(thr),
        ]);
        snr_pts.push((d, 10.0 * snr.log10()));
        ber_pts.push((d, ber.max(1e-300).log10()));
        thr_pts.push((d, thr / 1e3));
    }
    line_plot(
        &out.join("link_snr.png"),
        "OpenVLC link: SNR against distance",
        "distance (m)",
        "SNR (dB)",
        &[Series {
            label: "link budget (eqs. 1-4)".into(),
            points: snr_pts,
            bound: false,
        }],
    )?;
    line_plot(
        &out.join("link_ber.png"),
        "Manchester OOK: bit error rate",
        "distance (m)",
        "log10 BER, BER = Q(sqrt SNR)",
        &[Series {
            label: "standard Q-function".into(),
            points: ber_pts,
            bound: false,
        }],
    )?;
    line_plot(
        &out.join("link_throughput.png"),
        "OpenVLC throughput",
        "distance (m)",
        "throughput (kbit/s), 1024-bit frames",
        &[Series {
            label: "400 kbit/s x frame success".into(),
            points: thr_pts,
            bound: false,
        }],
    )?;
    // Eye diagram: the simulated light at 1 m with the link's noise, folded on two bit periods.
    let src = OpenVlc {
        bits: if size == Size::Tiny { 64 } else { 512 },
        samples_per_bit: 100,
        ..OpenVlc::default()
    };
    let w = src.light();
    let pr = P_T * link.eta(1.0);
    let sigma = noise_w / pr; // in units of the unit-mean light
    let mut rng = Rng::new(seed);
    let spb = src.samples_per_bit;
    let traces: Vec<Series> = w
        .samples
        .chunks(2 * spb)
        .take(40)
        .map(|c| Series {
            label: String::new(),
            points: c
                .iter()
                .enumerate()
                .map(|(i, v)| (i as f64 / spb as f64, v + sigma * rng.normal()))
                .collect(),
            bound: true,
        })
        .collect();
    let mut eye = traces;
    if let Some(first) = eye.first_mut() {
        first.label = "40 traces at 1 m".into();
    }
    line_plot(
        &out.join("eye.png"),
        "OpenVLC eye diagram at 1 m (simulated)",
        "time (bit periods)",
        "received light (unit mean)",
        &eye,
    )?;
    csv.write(&out.join("link.csv"))?;
    Ok("# link (Figs 11-12)\n\nThe OpenVLC link: received power by eqs. 1-4 (3 mW, a 10 degree beam, the PD's 0.8 mm \
        aperture), SNR against the photodiode's noise (25 pW/sqrt(Hz) over 1 MHz: our figure for a PDA10A-class \
        detector), BER = Q(sqrt SNR) with the **standard** Q-function Q(x) = erfc(x / sqrt 2) / 2: the paper's \
        Q_f = erfc(SNR / sqrt 2) feeds the SNR where its square root belongs and drops the 1/2, which is not a \
        probability law; throughput = 400 kbit/s x the success rate of 1024-bit frames. The eye diagram folds the \
        simulated waveform (LED tau 50 ns) with the link's noise at 1 m. Table: `link.csv`.\n\n\
        - ![link_snr.png](link_snr.png)\n- ![link_ber.png](link_ber.png)\n- ![link_throughput.png](link_throughput.png)\n- ![eye.png](eye.png)\n"
        .to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn q_function_known_values() {
        assert!((q(0.0) - 0.5).abs() < 1e-7);
        assert!((q(1.0) - 0.158_655_25).abs() < 1e-7);
        assert!((q(3.0) - 1.349_898e-3).abs() < 1e-8);
        assert!((erfc(-1.0) - 1.842_700_79).abs() < 1e-7);
    }
}
