//! The files a live calibration writes, as a start takes them: `[calibration] reference`
//! and `[sensor] file` may each be a file that exists, or one a live calibration will
//! write (the lab's first start: uncalibrated, or on the `[sensor]` keys' noise model;
//! `crate::daemon::calibration`).

use std::path::Path;

/// `[calibration] reference`: `Ok` for an existing file, or a missing one in an existing
/// folder (the daemon starts uncalibrated and `pptof calibrate --live` writes it there);
/// else what is allowed.
pub(super) fn check_reference(p: &Path) -> Result<(), &'static str> {
    written_later(p).map_err(|folder| {
        if folder {
            "an existing file, or one `pptof calibrate --live` will write in an existing \
             folder (create it: systemd's StateDirectory=pptof makes /var/lib/pptof)"
        } else {
            "a file (float64 N x 2 NPY from `pptof calibrate`)"
        }
    })
}

/// `[sensor] file`: as [`check_reference`], written by `pptof calibrate noise --live`
/// (until then the daemon uses the `[sensor]` keys' model).
pub(super) fn check_noise_file(p: &Path) -> Result<(), &'static str> {
    written_later(p).map_err(|folder| {
        if folder {
            "an existing file, or one `pptof calibrate noise --live` will write in an \
             existing folder (create it: systemd's StateDirectory=pptof makes /var/lib/pptof)"
        } else {
            "a file (TOML from `pptof calibrate noise`)"
        }
    })
}

/// `Ok` for an existing file or a missing one whose folder exists; `Err(true)` when the
/// folder is missing, `Err(false)` when the path is something other than a file.
fn written_later(p: &Path) -> Result<(), bool> {
    if p.exists() {
        return if p.is_file() { Ok(()) } else { Err(false) };
    }
    match p.parent().filter(|f| !f.as_os_str().is_empty()) {
        Some(folder) if !folder.is_dir() => Err(true),
        _ => Ok(()),
    }
}
