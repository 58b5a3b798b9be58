//! Reference curves of both sources from the forward model, shared by the tests.

use hw_sim::correlation::Correlation;
use hw_sim::threshold::ThresholdCircuit;
use pptof::depth::reference::ReferenceCurve;

fn curve(light: hw_sim::waveform::Waveform, half: f64, step: f64) -> ReferenceCurve {
    let th = ThresholdCircuit {
        volts_per_unit: 1.0,
        threshold_v: 0.0,
        amplitude_v: 1.8,
        noise_v: 0.0,
        jitter_s: 0.0,
        seed: 0,
    };
    let c = Correlation::new(&light, &th.reference(&light));
    let n = (2.0 * half / step).round() as usize + 1;
    let t = c.table(-half, step, n);
    ReferenceCurve::new((0..n).map(|i| t.lag(i)).collect(), t.values).unwrap()
}

/// OpenVLC's curve over +-600 ns at 0.5 ns.
pub fn openvlc() -> ReferenceCurve {
    curve(hw_sim::openvlc::OpenVlc::default().light(), 600e-9, 0.5e-9)
}

/// LiFiMAX's curve (512-symbol record) over +-100 ns at 20 ps.
pub fn lifimax() -> ReferenceCurve {
    let src = hw_sim::lifimax::LiFiMax {
        symbols: 512,
        ..Default::default()
    };
    curve(src.light(), 100e-9, 20e-12)
}
