//! Figs 11-12: the OpenVLC link. Link-budget SNR against distance (eqs. 1-4 with the PD's
//! noise), the bit error rate of Manchester OOK, throughput against distance, and eye
//! diagrams of the simulated waveform at four distances with their vertical and
//! horizontal openings.
//!
//! The paper writes BER = Q_f(sqrt SNR) with Q_f = erfc(SNR / sqrt 2), which mixes the SNR
//! with its square root and drops the 1/2; we use the standard Q-function,
//! Q(x) = erfc(x / sqrt 2) / 2, with BER = Q(sqrt SNR) for on-off keying at electrical SNR.

use super::output::{line_plot, num, paper_table, Csv, OutputError, Scale, Series};
use super::Size;
use hw_sim::channel::LosLink;
use hw_sim::openvlc::OpenVlc;
use pptof_base::rng::Rng;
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

/// The lowest BER drawn: below it (the lamp's near range) the curve would spend hundreds of
/// decades on error rates no link could measure; the table has them all.
const BER_FLOOR: f64 = 1e-12;

/// Distances of the eye diagrams, m. The paper's text does not give Fig. 12's distances
/// ("different distance ranges"); these span its link's usable range at 3 mW.
pub const EYE_DISTANCES_M: [f64; 4] = [0.5, 1.0, 1.5, 2.0];

/// Columns of `eye.csv`.
pub const EYE_COLUMNS: [&str; 5] = [
    "distance_m",
    "noise_sigma",
    "vertical_opening",
    "horizontal_opening_bits",
    "horizontal_opening_ns",
];

/// The vertical and horizontal openings of the eye of `noisy` (folded on periods of `spb`
/// samples), the samples told apart as ones and zeros by the noise-free waveform `clean`
/// (above or below its unit mean). At each phase the opening is the gap between the ones'
/// mean less three standard deviations and the zeros' mean plus three (the usual
/// mu +- 3 sigma eye opening); the vertical opening is the widest gap, the horizontal one
/// the longest run of phases with an open gap, in periods. A closed eye gives (gap, 0).
pub fn eye_openings(clean: &[f64], noisy: &[f64], spb: usize) -> (f64, f64) {
    let gap_at = |phase: usize| {
        let (mut one, mut zero) = ([0.0f64; 3], [0.0f64; 3]);
        for (c, v) in clean.iter().zip(noisy).skip(phase).step_by(spb) {
            let g = if *c > 1.0 { &mut one } else { &mut zero };
            *g = [g[0] + 1.0, g[1] + v, g[2] + v * v];
        }
        let stats = |g: [f64; 3]| {
            let mean = g[1] / g[0];
            (mean, (g[2] / g[0] - mean * mean).max(0.0).sqrt())
        };
        if one[0] < 2.0 || zero[0] < 2.0 {
            return f64::NEG_INFINITY;
        }
        let ((m1, s1), (m0, s0)) = (stats(one), stats(zero));
        (m1 - 3.0 * s1) - (m0 + 3.0 * s0)
    };
    let gaps: Vec<f64> = (0..spb).map(gap_at).collect();
    let vertical = gaps.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    // The longest run of open phases, around the period's end too.
    let (mut best, mut run) = (0usize, 0usize);
    for g in gaps.iter().chain(&gaps) {
        run = if *g > 0.0 { run + 1 } else { 0 };
        best = best.max(run);
    }
    (vertical, best.min(spb) as f64 / spb as f64)
}

/// The standard Q-function.
pub fn q(x: f64) -> f64 {
    0.5 * erfc(x / std::f64::consts::SQRT_2)
}

/// Two decimals, for titles.
fn fmt2(v: f64) -> String {
    format!("{v:.2}")
}

/// Length: one study's steps in order (simulate, estimate, tabulate, plot), as the paper's
/// figure reads.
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
    let mut at_1m = None;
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
        if ber >= BER_FLOOR {
            ber_pts.push((d, ber));
        }
        thr_pts.push((d, thr / 1e3));
        if k == 10 {
            // The paper's formula as written: erfc(SNR / sqrt 2), the SNR where sqrt SNR
            // belongs (it underflows to 0 past an SNR of about 38).
            let paper_ber = erfc(snr / std::f64::consts::SQRT_2);
            at_1m = Some((10.0 * snr.log10(), ber, paper_ber, thr));
        }
    }
    line_plot(
        &out.join("link_snr.png"),
        "OpenVLC link: SNR against distance",
        ("distance (m)", "SNR (dB)"),
        &[Series {
            label: "link budget (eqs. 1-4)".into(),
            points: snr_pts,
            bound: false,
        }],
        Scale::Linear,
    )?;
    let near = ber_pts.first().map_or(f64::NAN, |p| p.0);
    line_plot(
        &out.join("link_ber.png"),
        &format!("Manchester OOK: bit error rate ({near:.1} m on; below 1e-12 not drawn)"),
        ("distance (m)", "BER = Q(sqrt SNR), log scale"),
        &[Series {
            label: "standard Q-function".into(),
            points: ber_pts,
            bound: false,
        }],
        Scale::Log10,
    )?;
    line_plot(
        &out.join("link_throughput.png"),
        "OpenVLC throughput",
        ("distance (m)", "throughput (kbit/s), 1024-bit frames"),
        &[Series {
            label: "400 kbit/s x frame success".into(),
            points: thr_pts,
            bound: false,
        }],
        Scale::Linear,
    )?;
    // Eye diagrams (Fig. 12): the simulated light with the link's noise at each distance,
    // folded on two bit periods for the plot and on one for the openings.
    let src = OpenVlc {
        bits: if size == Size::Tiny { 64 } else { 512 },
        samples_per_bit: 100,
        ..OpenVlc::default()
    };
    let w = src.light();
    let spb = src.samples_per_bit;
    let mut eye_csv = Csv::new(&EYE_COLUMNS);
    let mut rows = Vec::new();
    if let Some((snr_db, ber, paper_ber, thr)) = at_1m {
        rows.push([
            "Fig. 11: BER at 1 m".to_string(),
            "BER = Q_f(sqrt SNR), Q_f = erfc(SNR / sqrt 2); no value in the text".into(),
            format!("{paper_ber:.1e} (its formula, SNR {snr_db:.1} dB)"),
            format!("{ber:.1e} (standard Q)"),
            "differs by design: the paper's formula is not a probability law".into(),
        ]);
        rows.push([
            "Fig. 11: throughput at 1 m".to_string(),
            "400 kbit/s (Table I)".into(),
            "-".into(),
            format!("{:.1} kbit/s", thr / 1e3),
            if thr >= 0.99 * RATE_BPS {
                "reproduced: the full rate".into()
            } else {
                "not reproduced: frames lost".into()
            },
        ]);
    }
    let (mut vertical, mut horizontal) = (Vec::new(), Vec::new());
    let mut images = String::new();
    for (k, &d) in EYE_DISTANCES_M.iter().enumerate() {
        let sigma = noise_w / (P_T * link.eta(d)); // in units of the unit-mean light
        let mut rng = Rng::new(seed ^ (k as u64) << 20);
        let noisy: Vec<f64> = w.samples.iter().map(|v| v + sigma * rng.normal()).collect();
        let (v_open, h_open) = eye_openings(&w.samples, &noisy, spb);
        let bit_ns = 1e9 / src.bit_rate_hz;
        eye_csv.push(vec![
            num(d),
            num(sigma),
            num(v_open),
            num(h_open),
            num(h_open * bit_ns),
        ]);
        vertical.push((d, v_open));
        let (v_clean, h_clean) = eye_openings(&w.samples, &w.samples, spb);
        rows.push([
            format!("Fig. 12: eye at {d} m"),
            "vertical and horizontal openings (figure only)".into(),
            format!("noiseless: vertical {v_clean:.2}, horizontal {h_clean:.2} bit"),
            format!("link noise: vertical {v_open:.2}, horizontal {h_open:.2} bit"),
            "no number in the paper's text to compare".into(),
        ]);
        horizontal.push((d, h_open));
        let mut eye: Vec<Series> = noisy
            .chunks(2 * spb)
            .take(40)
            .map(|c| Series {
                label: String::new(),
                points: c
                    .iter()
                    .enumerate()
                    .map(|(i, v)| (i as f64 / spb as f64, *v))
                    .collect(),
                bound: true,
            })
            .collect();
        if let Some(first) = eye.first_mut() {
            first.label = format!("40 traces at {d} m");
        }
        let name = format!("eye_{d:.1}m.png");
        line_plot(
            &out.join(&name),
            &format!(
                "OpenVLC eye at {d} m: vertical {}, horizontal {} bit",
                fmt2(v_open),
                fmt2(h_open)
            ),
            ("time (bit periods)", "received light (unit mean)"),
            &eye,
            Scale::Linear,
        )?;
        images.push_str(&format!("- ![{name}]({name})\n"));
    }
    line_plot(
        &out.join("eye_openings.png"),
        "OpenVLC eye openings against distance (mu +- 3 sigma)",
        ("distance (m)", "opening (unit-mean light; bit periods)"),
        &[
            Series {
                label: "vertical (unit-mean light)".into(),
                points: vertical,
                bound: false,
            },
            Series {
                label: "horizontal (bit periods)".into(),
                points: horizontal,
                bound: false,
            },
        ],
        Scale::Linear,
    )?;
    eye_csv.write(&out.join("eye.csv"))?;
    csv.write(&out.join("link.csv"))?;
    Ok(format!("# link (Figs 11-12)\n\nThe OpenVLC link: received power by eqs. 1-4 (3 mW, a 10 degree beam, the PD's 0.8 mm \
        aperture), SNR against the photodiode's noise (25 pW/sqrt(Hz) over 1 MHz: our figure for a PDA10A-class \
        detector), BER = Q(sqrt SNR) with the **standard** Q-function Q(x) = erfc(x / sqrt 2) / 2: the paper's \
        Q_f = erfc(SNR / sqrt 2) feeds the SNR where its square root belongs and drops the 1/2, which is not a \
        probability law; throughput = 400 kbit/s x the success rate of 1024-bit frames. The eye diagrams fold the \
        simulated waveform (LED tau 50 ns) with the link's noise at 0.5, 1, 1.5 and 2 m (the paper's text does not \
        give Fig. 12's distances); `eye.csv` has their vertical and horizontal openings (mu +- 3 sigma of the ones \
        and zeros at each phase of the bit). Tables: `link.csv`, `eye.csv`.\n\n## Against the paper\n\n{}\n\
        - ![link_snr.png](link_snr.png)\n- ![link_ber.png](link_ber.png)\n- ![link_throughput.png](link_throughput.png)\n\
        - ![eye_openings.png](eye_openings.png)\n{images}",
        paper_table(&rows)
    ))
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
