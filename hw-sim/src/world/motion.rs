//! Scenes that move: objects with `velocity_m_per_s` traced again at any time, and the
//! check that a renderer's table still covers a moved scene's delays.

use super::{PixelMap, Renderer, World};

impl World {
    /// Whether any object moves (`velocity_m_per_s`).
    pub fn moving(&self) -> bool {
        self.scene.moving()
    }

    /// The pixel map at `t_s` seconds after the scene's epoch (when its objects are where
    /// the file puts them), each object moved by its velocity; the scene's own map when
    /// nothing moves.
    pub fn pixels_at(&self, t_s: f64) -> PixelMap {
        if !self.moving() {
            return self.pixels.clone();
        }
        self.trace(&self.scene.primitives_at(t_s))
    }
}

impl Renderer {
    /// Whether every lit pixel of `p` lies within the delays this renderer covers.
    pub fn covers(&self, p: &PixelMap) -> bool {
        let inside = |tau: f64| tau >= self.covers.0 && tau <= self.covers.1;
        p.tau_s
            .iter()
            .zip(&p.signal_e)
            .all(|(&tau, &e)| e <= 0.0 || inside(tau))
            && p.echoes.iter().all(|&(tau, _)| inside(tau))
    }
}
