//! The test's screen: a bound on every rival's g from the pixel's own fit, which passes
//! most bright pixels without the grid (the module comment of `distant`, "The screen"),
//! and the per-pixel quantities it needs, which a caller holding the samples plane by
//! plane (a vector block) computes for many pixels at once.

use super::*;

/// Whether a pixel passes the test without its grid of g: with r = m~ - g_in c^(tau^)
/// (orthogonal to the unit template), every rival's g = g_in rho + <r, c^(tau_k)> <= g_in
/// rho + |r| sqrt(1 - rho^2), which increases with rho up to g_in / |m~|; so when the
/// pixel's own fit correlation g_in / |m~| exceeds `rho_max`, no rival's g exceeds B = g_in
/// rho_max + |r| sqrt(1 - rho_max^2), and B^2 below `floor` (= g_in^2 - z^2 sigma^2) passes
/// the pixel as the full test would. A bright pixel of a window whose rivals look unlike
/// its target passes here, at the cost of a few multiplications instead of M per grid point.
#[inline]
pub(super) fn screen_passes(g_in: f64, energy: f64, floor: f64, rho_max: f64) -> bool {
    let norm = energy.sqrt();
    if !(floor > 0.0 && g_in > 0.0 && g_in > rho_max * norm) {
        return false;
    }
    let r = (energy - g_in * g_in).max(0.0).sqrt();
    // 1e-6 |m~|: how far below the floor the full test's exact search still counts a rival.
    let b = g_in * rho_max + r * (1.0 - rho_max * rho_max).max(0.0).sqrt() + 1e-6 * norm;
    b <= 0.0 || b * b < floor
}

impl Distant {
    /// [`Distant::rho_max`] for the plan's fine templates (`fine`, rows of `stride` values
    /// from `tau0` every `step` seconds, the unit template first), with the coarse grid's
    /// slack `coarse_slack` per unit |m~|.
    pub(in crate::depth::ml) fn set_screen(
        &mut self,
        fine: &[f64],
        stride: usize,
        (tau0, step): (f64, f64),
        m: usize,
        coarse_slack: f64,
    ) {
        let margin = 2.0 * coarse_slack + self.epsilon;
        let n = fine.len() / stride;
        self.rho_max = (0..n)
            .map(|j| {
                let worst = self.likest_rival(&fine[j * stride..][..m], tau0 + j as f64 * step);
                // No rival at all: nothing to bound (the full test finds none either).
                if worst == f64::NEG_INFINITY || !margin.is_finite() {
                    1.0
                } else {
                    (worst + margin).min(1.0) as f32
                }
            })
            .collect();
    }
}

impl MlPlan {
    /// The fine delay j nearest the path `path_m` (m) and its unit template c^(tau_j) (M
    /// values), which the test compares the pixel's samples with; None without the test
    /// or where the path lies before the fine grid (or is NaN), which the test leaves
    /// alone.
    #[inline]
    pub(crate) fn distant_row(&self, path_m: f64) -> Option<(usize, &[f64])> {
        self.distant.as_ref()?;
        // Rounded half away from zero, as f64::round, without its library call.
        let x = (path_m / SPEED_OF_LIGHT - self.tau0) / self.step;
        if x.is_nan() || x <= -0.5 {
            return None;
        }
        let j = ((x + 0.5) as usize).min(self.n_fine - 1);
        Some((j, &self.fine[j * 2 * self.mp..][..self.m]))
    }

    /// The level a rival's g must reach to make the pixel ambiguous, g_in^2 - z^2 sigma^2,
    /// for its centred samples' correlation `g_in` with [`MlPlan::distant_row`]'s template
    /// and their energy |m~|^2; sigma is the noise if known, else the fit's residual. None
    /// where no finite sigma is at hand (the test then leaves the pixel alone).
    #[inline]
    pub(super) fn distant_floor(&self, g_in: f64, energy: f64, sigma: Option<f64>) -> Option<f64> {
        let d = self.distant.as_ref()?;
        let dof = self.m - self.offset.unknowns();
        let s = match sigma {
            Some(s) => s,
            None if dof > 0 => ((energy - g_in * g_in).max(0.0) / dof as f64).sqrt(),
            None => return None,
        };
        (s > 0.0 && s.is_finite()).then_some(g_in * g_in - d.z * d.z * s * s)
    }

    /// Whether [`MlPlan::distant_check`] would return a valid pixel unchanged on its screen
    /// alone (see [`screen_passes`]): `j` and `g_in` as for [`MlPlan::distant_floor`], which
    /// a caller holding the samples plane by plane computes for a block of pixels at once.
    /// False where the full test must decide (or would leave the pixel alone: a caller
    /// then runs [`MlPlan::distant_check`], which says so).
    #[inline]
    pub(crate) fn distant_screened(
        &self,
        j: usize,
        g_in: f64,
        energy: f64,
        sigma: Option<f64>,
    ) -> bool {
        let Some(d) = &self.distant else {
            return false;
        };
        self.distant_floor(g_in, energy, sigma)
            .is_some_and(|floor| screen_passes(g_in, energy, floor, d.rho_max[j] as f64))
    }
}
