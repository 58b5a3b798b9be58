//! What Royale sees without opening a camera for capture: each connected camera's id,
//! access level and use cases (`pptof board --royale`, `pptof doctor --royale`).

use super::api::{self, Api, RoyaleError};

/// A connected camera as Royale describes it.
#[derive(Debug, Clone, PartialEq)]
pub struct Found {
    pub id: String,
    pub access_level: u32,
    pub use_cases: Vec<String>,
}

/// The cameras Royale sees through `library` with `activation_code`, each with its access
/// level and use cases (for `pptof board --royale` and `pptof doctor`).
pub fn survey(
    library: &std::path::Path,
    activation_code: Option<&str>,
) -> Result<Vec<Found>, RoyaleError> {
    let api = Api::load(library)?;
    let code = api::c_string("the activation code", activation_code.unwrap_or(""))?;
    // SAFETY (below): an open manager and camera handles, pointers to locals; every
    // string array is taken and freed by take_strings, every handle destroyed.
    let manager = unsafe { (api.create_with_code)(code.as_ptr()) };
    if manager == 0 {
        return Err(RoyaleError::Manager);
    }
    let mut n = 0u32;
    let ids = unsafe {
        let p = (api.get_connected)(manager, &mut n);
        api.take_strings(p, n)
    };
    let mut out = Vec::new();
    let mut result = Ok(());
    for id in ids {
        let cid = api::c_string("the camera id", &id)?;
        let cam = unsafe { (api.create_camera)(manager, cid.as_ptr()) };
        if cam == 0 {
            result = Err(RoyaleError::Open(id));
            break;
        }
        let r = unsafe {
            let mut level = 0u32;
            let (mut names, mut k) = (std::ptr::null_mut(), 0u32);
            api.check("initialize", (api.initialize)(cam))
                .and_then(|_| {
                    api.check("get_access_level", (api.get_access_level)(cam, &mut level))
                })
                .and_then(|_| {
                    api.check(
                        "get_use_cases",
                        (api.get_use_cases)(cam, &mut names, &mut k),
                    )
                })
                .map(|_| Found {
                    id: id.clone(),
                    access_level: level,
                    use_cases: api.take_strings(names, k),
                })
        };
        unsafe { (api.destroy_camera)(cam) };
        match r {
            Ok(f) => out.push(f),
            Err(e) => {
                result = Err(e);
                break;
            }
        }
    }
    unsafe { (api.destroy_manager)(manager) };
    result.map(|_| out)
}
