//! What a sweep's first depth frame says about the sweep on this bench: a sweep that
//! leaves (almost) no pixel valid cannot reach depth here, and the operator is told so at
//! once, with the reasons the frame gives and what to change, rather than left with a
//! stream of empty frames (the lab default once swept four delays that no pixel of its own
//! bench passed detection with).

use crate::depth::Validity;

/// Below this share of needed pixels valid, a sweep's first frame is reported.
pub const FEW_VALID: f64 = 0.01;

/// The note for sweep `name`'s first frame, if its valid share is below [`FEW_VALID`]: the
/// valid count, the three commonest reasons, and what would help with the commonest.
pub fn first_frame_note(name: &str, validity: &[u8]) -> Option<String> {
    let mut n = [0usize; 256];
    for &c in validity {
        n[c as usize] += 1;
    }
    let needed = validity.len() - n[Validity::NotNeeded as usize];
    let valid = n[Validity::Valid as usize];
    if needed == 0 || valid as f64 >= FEW_VALID * needed as f64 {
        return None;
    }
    let mut reasons: Vec<(usize, Validity)> = Validity::ALL
        .iter()
        .filter(|&&v| !matches!(v, Validity::Valid | Validity::NotNeeded))
        .map(|&v| (n[v as usize], v))
        .filter(|(k, _)| *k > 0)
        .collect();
    reasons.sort_by_key(|r| std::cmp::Reverse(r.0));
    let listed: Vec<String> = reasons
        .iter()
        .take(3)
        .map(|(k, v)| format!("{} {k}", v.reason()))
        .collect();
    // "No light" is where the lamp does not reach: the commonest reason among the lit.
    let lit_reason = reasons.iter().find(|(_, v)| *v != Validity::NoLight);
    let advice = match lit_reason.map(|r| r.1) {
        Some(Validity::NoSignal) => {
            "the samples are below detection: average more frames per delay \
             (frames_per_delay), lengthen the exposure, or plan a sweep for this bench \
             (`pptof plan --scene SCENE --range-m NEAR,FAR --target-mm T`)"
        }
        Some(Validity::Saturated) => "the taps saturate: shorten the exposure",
        Some(Validity::Ambiguous) => {
            "the window is narrower than the correlation's lobe spacing: state the nearest \
             and farthest surfaces ([depth] surfaces_m) or sweep wider"
        }
        Some(Validity::PeakOutsideWindow) => {
            "the surfaces' peaks fall outside the swept delays: move or widen the window"
        }
        _ => "see docs/depth.md for what each validity code asks of a sweep",
    };
    Some(format!(
        "sweep `{name}`: its first depth frame has {valid} of {needed} pixels valid ({}): {advice}",
        listed.join(", ")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame of mostly undetected pixels is reported with its reasons and the advice for
    /// them; one with enough valid pixels, or whose pixels are all not needed, is not.
    #[test]
    fn a_first_frame_without_depth_is_reported_with_its_reasons() {
        let mut v = vec![Validity::NoSignal as u8; 900];
        v.extend(vec![Validity::NoLight as u8; 300]);
        v.extend(vec![Validity::Valid as u8; 5]);
        let note = first_frame_note("m4", &v).unwrap();
        assert!(note.starts_with("sweep `m4`: its first depth frame has 5 of 1205 pixels valid (no signal 900, no light 300)"), "{note}");
        assert!(note.contains("frames_per_delay"), "{note}");
        v.extend(vec![Validity::Valid as u8; 20]);
        assert_eq!(first_frame_note("m4", &v), None);
        let mut sat = vec![Validity::Saturated as u8; 100];
        sat.extend(vec![Validity::NotNeeded as u8; 10_000]);
        assert!(first_frame_note("s", &sat)
            .unwrap()
            .contains("shorten the exposure"));
        assert_eq!(
            first_frame_note("n", &[Validity::NotNeeded as u8; 10]),
            None
        );
    }
}
