//! The open camera's calibrated lens, as Royale gives it (`get_lens_parameters`).

use super::{abi, RoyaleCamera};

impl RoyaleCamera {
    /// The camera's calibrated lens (`get_lens_parameters`), or `None` where Royale has
    /// none to give (the scene's pinhole is then used).
    pub fn lens(&self) -> Option<pptof_base::lens::Lens> {
        let mut p = std::mem::MaybeUninit::<abi::LensParameters>::zeroed();
        // SAFETY: an open camera handle and a zeroed struct Royale fills; its radial
        // values are read within their count, then freed by Royale's own function.
        unsafe {
            let s = (self.api.get_lens)(self.camera, p.as_mut_ptr());
            if s != abi::SUCCESS {
                tracing::warn!("Royale has no lens parameters: {}", self.api.status_text(s));
                return None;
            }
            let l = p.assume_init_mut();
            let mut radial = [0.0f64; 3];
            let v = &l.distortion_radial;
            if !v.values.is_null() {
                for (k, r) in radial.iter_mut().enumerate().take(v.nr_of_values as usize) {
                    *r = *v.values.add(k) as f64;
                }
            }
            let lens = pptof_base::lens::Lens {
                focal_px: (l.focal_length.first as f64, l.focal_length.second as f64),
                centre_px: (
                    l.principal_point.first as f64,
                    l.principal_point.second as f64,
                ),
                radial,
                tangential: (
                    l.distortion_tangential.first as f64,
                    l.distortion_tangential.second as f64,
                ),
            };
            (self.api.free_lens)(l);
            let ok = lens.focal_px.0 > 0.0 && lens.focal_px.1 > 0.0;
            ok.then_some(lens)
        }
    }
}
