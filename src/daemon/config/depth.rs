//! `[depth]`: the estimator, its threads, and what a valid pixel must pass.

use super::{Check, ConfigError};
use serde::Deserialize;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimatorName {
    Ml,
    Paper,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OffsetMode {
    Free,
    Zero,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthSection {
    pub estimator: EstimatorName,
    pub offset: OffsetMode,
    /// Depth worker threads (each takes whole sweeps).
    pub workers: usize,
    /// Threads per frame inside one worker (0: the machine's cores).
    pub threads: usize,
    /// Sweeps waiting for the depth stage before new ones are dropped.
    pub queue: usize,
    /// Depth range of interest [near, far], m: delays that cannot see it are not swept.
    pub range_m: Option<[f64; 2]>,
    /// `SCHED_FIFO` priority of the depth threads, 1-99; 0 keeps the ordinary scheduler
    /// (`super::realtime`). Refused without the right (`LimitRTPRIO=`), the threads run
    /// at the ordinary priority and the log says so.
    pub realtime_priority: u8,
    /// Probability per pixel that one without light is marked valid (of one without
    /// signal, with `[sensor] noise = "residual"`).
    pub false_alarm: f64,
    /// With the noise model: the probability that a pixel lit only by unmodulated
    /// (ambient) light is marked valid [default: false_alarm].
    pub modulation_false_alarm: Option<f64>,
    /// The test for mixed pixels (flying pixels at depth edges), with the noise model.
    pub mixed: MixedTest,
    /// How often the fit test (and the steady-light test) flags a pixel with one echo.
    pub mixed_false_alarm: f64,
    /// The steady-light test (`crate::depth::steady_light`): a valid pixel whose A + B
    /// changed across its sweep beyond its noise is mixed, at `mixed_false_alarm`. Off
    /// where room lamps flicker between frames.
    pub steady_light: SteadyLightTest,
    /// The distant-hypothesis test: a valid delay must fit clearly better than every
    /// other lobe's delay the scene can produce (code 10, "ambiguous", otherwise).
    pub ambiguity: AmbiguityTest,
    /// The rate at which a surface at another lobe's delay passes the test as valid.
    pub ambiguity_false_alarm: f64,
    /// The multipath bound (docs/depth.md, "Multipath"): each valid pixel's bound widened
    /// to cover later returns inside the main lobe that its samples cannot exclude.
    pub multipath: MultipathMode,
    /// The rate at which a pixel's returns spread beyond what the bound allows.
    pub multipath_rate: f64,
    /// The z-depths [near, far] of the nearest and farthest surfaces the camera can see,
    /// m: the test considers only the paths they can produce. Not given: from the camera
    /// itself to every lag the reference covers (a narrow window then cannot tell a target
    /// from a side lobe of a far wall, and says so).
    pub surfaces_m: Option<[f64; 2]>,
    /// The pixels the scene needs: an NPY (uint8 or bool, H x W) or a PNG (8- or 16-bit
    /// grayscale) of the sensor's size, nonzero where needed; the others are not estimated
    /// and get validity 9, "not needed".
    pub mask: Option<std::path::PathBuf>,
}

/// How mixed pixels are found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MixedTest {
    /// The goodness of fit under the known noise: a residual beyond the chi^2 quantile.
    Fit,
    Off,
}

/// Whether the steady-light test runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SteadyLightTest {
    /// At `mixed_false_alarm`.
    Test,
    Off,
}

/// Whether the multipath bound is applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MultipathMode {
    /// The one-echo bound.
    Off,
    /// At `multipath_rate`.
    Bound,
}

/// Whether the distant-hypothesis test runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AmbiguityTest {
    /// At `ambiguity_false_alarm`.
    Test,
    Off,
}

impl Default for DepthSection {
    fn default() -> Self {
        DepthSection {
            estimator: EstimatorName::Ml,
            offset: OffsetMode::Free,
            workers: 1,
            threads: 0,
            queue: 2,
            range_m: None,
            realtime_priority: 10,
            false_alarm: 1e-6,
            modulation_false_alarm: None,
            mixed: MixedTest::Fit,
            mixed_false_alarm: 1e-4,
            steady_light: SteadyLightTest::Test,
            ambiguity: AmbiguityTest::Test,
            ambiguity_false_alarm: 1e-6,
            multipath: MultipathMode::Off,
            multipath_rate: 1e-3,
            surfaces_m: None,
            mask: None,
        }
    }
}

impl Check<'_> {
    /// `[depth]`'s values within their ranges.
    pub(super) fn depth(&self, p: &DepthSection) -> Result<(), ConfigError> {
        self.range("depth", "workers", p.workers, 1, 64)?;
        self.range("depth", "threads", p.threads, 0, 256)?;
        self.range("depth", "queue", p.queue, 1, 64)?;
        self.range("depth", "realtime_priority", p.realtime_priority, 0, 99)?;
        if !(p.false_alarm > 0.0 && p.false_alarm <= 0.1) {
            return Err(self.fail(
                "depth",
                "false_alarm",
                p.false_alarm.to_string(),
                "above 0, at most 0.1 (per pixel, e.g. 1e-6)",
            ));
        }
        if let Some(r) = p.modulation_false_alarm {
            self.rate("depth", "modulation_false_alarm", r)?;
        }
        self.rate("depth", "mixed_false_alarm", p.mixed_false_alarm)?;
        self.rate("depth", "ambiguity_false_alarm", p.ambiguity_false_alarm)?;
        if !(p.multipath_rate > 0.0 && p.multipath_rate < 0.5) {
            return Err(self.fail(
                "depth",
                "multipath_rate",
                p.multipath_rate.to_string(),
                "above 0 and below 0.5",
            ));
        }
        for (key, span) in [("surfaces_m", p.surfaces_m), ("range_m", p.range_m)] {
            if let Some([near, far]) = span {
                if !(near.is_finite() && far.is_finite() && 0.0 <= near && near < far && far <= 1e3)
                {
                    return Err(self.fail(
                        "depth",
                        key,
                        format!("[{near}, {far}]"),
                        "[near, far] with 0 <= near < far <= 1000 m",
                    ));
                }
            }
        }
        Ok(())
    }
}
