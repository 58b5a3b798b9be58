//! Depth from correlation samples: delay sets, the reference curve, the estimators, the
//! Cramér–Rao bound and the bistatic geometry (paper sections IV and IV-A).
//!
//! **Imports:** `acquisition`, `device` and the layers below them, and `pptof-base` and
//! `pptof-protocol`'s plain types (camera_info); the simulator only where a scene file's
//! geometry is read (`placement`, `intrinsics`) and the forward model's curves
//! (`model_curves`). Nothing here knows a socket or the daemon.

pub mod accuracy;
pub mod calibration;
pub mod crlb;
pub mod delay_set;
pub mod detection;
pub mod estimate;
pub mod frame;
pub mod geometry;
pub mod inputs;
pub mod intrinsics;
pub mod marks;
pub mod matched_filter;
pub mod ml;
pub mod model_curves;
pub mod noise;
pub mod parametric;
pub mod photon_transfer;
pub mod placement;
pub mod planner;
pub mod reference;
pub mod steady_light;

pub use estimate::{Offset, PixelEstimate, Validity};
