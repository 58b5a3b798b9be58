//! The bench geometry of a stage's [`Setup`] (a wire type of `pptof_protocol`, which a
//! recording stores so a replay is the same stage).

use crate::depth::placement::Placement;
use pptof_protocol::setup::Setup;

/// The bench geometry the stage places depth with: the scene's, its pinhole replaced by
/// the camera's own lens where the camera reported one (Royale's), d_o the setup's.
/// Clients that place a frame (grab, replay) take it from here too, so their clouds and
/// camera_info are the daemon's. `None` without a scene file.
pub fn placement(setup: &Setup) -> Result<Option<Placement>, String> {
    let Some(text) = &setup.scene_toml else {
        return Ok(None);
    };
    let cfg = hw_sim::scene::SceneConfig::parse(text, std::path::Path::new("setup scene"))
        .map_err(|e| e.to_string())?;
    let p = Placement::from_scene(&cfg, Some(setup.depth_offset_m));
    Ok(Some(match &setup.lens {
        Some(lens) => p.with_lens(lens),
        None => p,
    }))
}
