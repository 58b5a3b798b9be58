//! Plans in bench seconds: the exposure as a variable beside the delays and the frames.
//!
//! A longer exposure collects more light per raw frame, so fewer frames reach a target:
//! the amplitude a grows with the exposure while the noise grows only as the square root of
//! its shot part (the read noise and the rounding stay). But a raw frame then also takes
//! longer: its period is at least the exposure plus the camera's readout and at least one
//! over the camera's rate, and the brightest pixel the plan needs must stay below full
//! scale. So a plan is made at the exposure now, at the longest one the camera's rate
//! allows without slowing it (the "knee"), and at the longest one before the brightest
//! planned tap comes within [`SATURATION_SIGMAS`] of full scale; the one of fewest bench
//! seconds (raw frames times the frame period) wins. Bench time is linear in the frames
//! and the frames fall as one over the exposure's light, so between those candidates
//! nothing is faster: below the knee a longer exposure is free, above it each frame costs
//! its exposure.
//!
//! `pptof plan` plans so from a scene file, the daemon's `scheme = "target"` sweeps from
//! the last depth frame.

use super::{Plan, PlanError};
use crate::depth::noise::SensorNoise;

/// A tap's noise margin to full scale the chosen exposure keeps, standard deviations.
pub const SATURATION_SIGMAS: f64 = 5.0;

/// What bounds the camera's frame period and exposure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraTiming {
    /// The camera's rate, Hz: a frame period is at least one over it.
    pub frame_rate_hz: f64,
    /// The readout after each exposure, µs: a frame period is at least the exposure plus it.
    pub readout_us: u32,
    /// The exposures the camera takes, µs (inclusive).
    pub exposure_limits_us: (u32, u32),
}

impl CameraTiming {
    /// The frame period at `exposure_us`, µs.
    pub fn period_us(&self, exposure_us: u32) -> f64 {
        (1e6 / self.frame_rate_hz).max(exposure_us as f64 + self.readout_us as f64)
    }

    /// The longest exposure that keeps the camera's full rate, µs.
    pub fn knee_us(&self) -> f64 {
        1e6 / self.frame_rate_hz - self.readout_us as f64
    }
}

/// A tap's room to full scale and its noise, for the saturation limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TapRoom {
    /// Full scale minus the tap's black level, DN.
    pub room_dn: f64,
    pub electrons_per_dn: f64,
    pub read_noise_e: f64,
    pub quantized: bool,
}

impl TapRoom {
    /// The room of a tap of full scale `full_scale_dn` under the model `noise` (whose dark
    /// offset is the two taps' black levels).
    pub fn of(noise: &SensorNoise, full_scale_dn: f64) -> TapRoom {
        TapRoom {
            room_dn: full_scale_dn - 0.5 * noise.dark_offset_dn.max(0.0),
            electrons_per_dn: noise.electrons_per_dn,
            read_noise_e: noise.read_noise_e,
            quantized: noise.quantized,
        }
    }

    /// The longest exposure (µs, 1 to 50000) at which a tap that reads `tap_dn` above black
    /// at `at_us` stays [`SATURATION_SIGMAS`] below full scale.
    pub fn exposure_us(&self, tap_dn: f64, at_us: f64) -> f64 {
        const MOST_US: f64 = 50_000.0;
        // No light on the planned pixels: nothing saturates.
        if !(tap_dn.is_finite() && tap_dn > 0.0 && at_us > 0.0) {
            return MOST_US;
        }
        let q = if self.quantized { 1.0 / 12.0 } else { 0.0 };
        let fits = |us: f64| {
            let t = tap_dn * us / at_us;
            let var =
                t / self.electrons_per_dn + (self.read_noise_e / self.electrons_per_dn).powi(2) + q;
            t + SATURATION_SIGMAS * var.sqrt() <= self.room_dn
        };
        if !fits(1.0) {
            return 1.0;
        }
        if fits(MOST_US) {
            return MOST_US;
        }
        let (mut lo, mut hi) = (1.0, MOST_US);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if fits(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    }
}

/// A plan at one exposure and its bench time.
#[derive(Debug, Clone, PartialEq)]
pub struct Timed {
    pub plan: Plan,
    pub exposure_us: u32,
    pub frame_rate_hz: f64,
    pub bench_seconds: f64,
}

impl Timed {
    fn at(plan: Plan, exposure_us: u32, camera: &CameraTiming) -> Timed {
        let period = camera.period_us(exposure_us);
        Timed {
            bench_seconds: plan.raw_frames() as f64 * period * 1e-6,
            frame_rate_hz: 1e6 / period,
            exposure_us,
            plan,
        }
    }
}

/// The plan of fewest bench seconds and the one at the exposure now.
#[derive(Debug, Clone)]
pub struct Choice {
    /// The fastest plan (the one at the exposure now where nothing beats it).
    pub best: Timed,
    /// The plan at the exposure now; the error where it cannot reach the target.
    pub current: Result<Timed, PlanError>,
    /// The other exposures tried, µs.
    pub tried_us: Vec<u32>,
    /// The saturation limit, µs.
    pub saturation_us: f64,
}

/// The exposures tried besides `current_us`: the knee and the saturation limit, within the
/// camera's exposures, never above the saturation limit.
pub fn candidates(current_us: u32, saturation_us: f64, camera: &CameraTiming) -> Vec<u32> {
    let (lo, hi) = camera.exposure_limits_us;
    let mut v: Vec<u32> = [saturation_us.min(camera.knee_us()), saturation_us]
        .iter()
        .map(|&us| (us.floor().max(1.0) as u32).clamp(lo.max(1), hi.max(lo.max(1))))
        .filter(|&us| us != current_us && us as f64 <= saturation_us)
        .collect();
    v.dedup();
    v
}

/// Plan at `current_us` and (unless `keep`) at [`candidates`]; `plan_at` plans at one
/// exposure. The error of the plan now where no exposure reaches the target.
pub fn choose(
    current_us: u32,
    keep: bool,
    saturation_us: f64,
    camera: &CameraTiming,
    plan_at: impl Fn(u32) -> Result<Plan, PlanError>,
) -> Result<Choice, PlanError> {
    let current = plan_at(current_us).map(|p| Timed::at(p, current_us, camera));
    let tried_us = if keep {
        Vec::new()
    } else {
        candidates(current_us, saturation_us, camera)
    };
    let mut best: Option<Timed> = current.as_ref().ok().cloned();
    for &e in &tried_us {
        // A candidate that cannot reach the target is just not the best.
        if let Ok(p) = plan_at(e) {
            let t = Timed::at(p, e, camera);
            if best
                .as_ref()
                .is_none_or(|b| t.bench_seconds < b.bench_seconds)
            {
                best = Some(t);
            }
        }
    }
    match best {
        Some(best) => Ok(Choice {
            best,
            current,
            tried_us,
            saturation_us,
        }),
        None => Err(current.expect_err("a plan now would be the best")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::planner::Prediction;
    use crate::device::delay::DelayPs;

    fn plan(raw: usize) -> Plan {
        Plan {
            delays: (0..4).map(|j| DelayPs(17_500 + 1000 * j)).collect(),
            frames_per_delay: raw / 4,
            predicted: Prediction {
                median_m: 0.0,
                p99_m: 0.0,
                max_m: 0.0,
            },
            lobes: None,
        }
    }

    const CAMERA: CameraTiming = CameraTiming {
        frame_rate_hz: 45.0,
        readout_us: 2000,
        exposure_limits_us: (10, 10_000),
    };

    #[test]
    fn the_period_is_the_rate_s_until_the_exposure_and_readout_exceed_it() {
        assert!((CAMERA.period_us(5000) - 1e6 / 45.0).abs() < 1e-9);
        assert_eq!(CAMERA.period_us(30_000), 32_000.0);
        assert!((CAMERA.knee_us() - (1e6 / 45.0 - 2000.0)).abs() < 1e-9);
    }

    #[test]
    fn the_saturation_limit_keeps_five_sigma_of_room() {
        let room = TapRoom {
            room_dn: 4095.0 - 64.0,
            electrons_per_dn: 1.0,
            read_noise_e: 5.0,
            quantized: true,
        };
        // 1000 DN at 5000 us: the limit t with t + 5 sqrt(t + 25 + 1/12) = 4031.
        let us = room.exposure_us(1000.0, 5000.0);
        let t = 1000.0 * us / 5000.0;
        let margin = room.room_dn - t - 5.0 * (t + 25.0 + 1.0 / 12.0).sqrt();
        assert!(margin.abs() < 1e-3, "{us} us leaves {margin} DN");
        assert_eq!(room.exposure_us(0.0, 5000.0), 50_000.0);
        assert_eq!(room.exposure_us(f64::NAN, 5000.0), 50_000.0);
        assert_eq!(room.exposure_us(1e9, 5000.0), 1.0);
    }

    #[test]
    fn candidates_stay_within_the_camera_and_below_saturation() {
        // Saturation above the camera's longest exposure: the knee and the longest.
        assert_eq!(candidates(5000, 40_000.0, &CAMERA), vec![10_000]);
        let c = candidates(5000, 7000.5, &CAMERA);
        assert_eq!(c, vec![7000]);
        // Saturation below the knee: only the limit itself, once.
        assert_eq!(candidates(5000, 3000.0, &CAMERA), vec![3000]);
        // The current exposure is not tried twice.
        assert_eq!(candidates(3000, 3000.0, &CAMERA), Vec::<u32>::new());
    }

    #[test]
    fn the_fastest_plan_wins_and_the_current_one_is_kept_beside_it() {
        // Frames fall as one over the exposure: 400 raw frames at 1000 us.
        let at = |us: u32| -> Result<Plan, PlanError> {
            let raw = (400.0 * 1000.0 / us as f64).ceil() as usize;
            Ok(plan(raw.div_ceil(4) * 4))
        };
        let c = choose(1000, false, 30_000.0, &CAMERA, at).unwrap();
        // The knee (20222 us) beats 10000 us? No: the camera stops at 10000 us.
        assert_eq!(c.tried_us, vec![10_000]);
        assert_eq!(c.best.exposure_us, 10_000);
        assert_eq!(c.best.plan.raw_frames(), 40);
        assert!((c.best.bench_seconds - 40.0 / 45.0).abs() < 1e-9);
        let now = c.current.unwrap();
        assert_eq!(now.plan.raw_frames(), 400);
        let keep = choose(1000, true, 30_000.0, &CAMERA, at).unwrap();
        assert_eq!(keep.best, now);
        assert!(keep.tried_us.is_empty());
    }

    #[test]
    fn a_longer_exposure_can_reach_what_the_current_one_cannot() {
        let at = |us: u32| -> Result<Plan, PlanError> {
            if us < 5000 {
                Err(PlanError::EmptyPopulation)
            } else {
                Ok(plan(100))
            }
        };
        let c = choose(1000, false, 8000.0, &CAMERA, at).unwrap();
        assert!(c.current.is_err());
        assert_eq!(c.best.exposure_us, 8000);
        assert!(choose(1000, true, 8000.0, &CAMERA, at).is_err());
    }
}
