//! `[calibration] reference` as a start takes it: a file that exists, or one a live
//! calibration will write (the lab's first start, uncalibrated: `crate::daemon::calibration`).

use std::path::Path;

/// `Ok` for an existing file, or a missing one in an existing folder (the daemon starts
/// uncalibrated and `pptof calibrate --live` writes it there); else what is allowed.
pub(super) fn check_reference(p: &Path) -> Result<(), &'static str> {
    if p.exists() {
        return if p.is_file() {
            Ok(())
        } else {
            Err("a file (float64 N x 2 NPY from `pptof calibrate`)")
        };
    }
    match p.parent().filter(|f| !f.as_os_str().is_empty()) {
        Some(folder) if !folder.is_dir() => Err(
            "an existing file, or one `pptof calibrate --live` will write in an existing \
             folder (create it: systemd's StateDirectory=pptof makes /var/lib/pptof)",
        ),
        _ => Ok(()),
    }
}
