//! The daemon's socket on the file system: whether the path may be taken (nobody listens,
//! and it is not someone's file), binding it with its mode and group.

/// Whether the daemon may take the socket path: nobody listens on it, and whatever is
/// there is a (stale) socket, never a file of someone's that binding would delete. Checked
/// before any instrument is opened, so a second daemon touches none of the first's.
pub(super) fn check_free(path: &std::path::Path) -> Result<(), super::DaemonError> {
    use std::os::unix::fs::FileTypeExt;
    let fail = |message: String| super::DaemonError::Socket {
        path: path.to_owned(),
        message,
    };
    let max = super::config::SOCKET_PATH_MAX;
    if path.as_os_str().len() > max {
        return Err(fail(format!(
            "a path of {} bytes; a Unix socket takes at most {max}",
            path.as_os_str().len()
        )));
    }
    if std::os::unix::net::UnixStream::connect(path).is_ok() {
        return Err(fail("another daemon is listening on it".into()));
    }
    match path.symlink_metadata() {
        Ok(m) if !m.file_type().is_socket() => Err(fail(
            "it exists and is not a socket; refusing to replace it (name another path with --socket or [daemon] socket)".into(),
        )),
        _ => Ok(()),
    }
}

pub(super) fn bind(
    path: &std::path::Path,
    cfg: &super::config::Config,
) -> Result<tokio::net::UnixListener, super::DaemonError> {
    let fail = |message: String| super::DaemonError::Socket {
        path: path.to_owned(),
        message,
    };
    check_free(path)?;
    if path.symlink_metadata().is_ok() {
        std::fs::remove_file(path)
            .map_err(|e| fail(format!("cannot remove the stale socket: {e}")))?;
    }
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() && !dir.is_dir() {
            return Err(fail(format!(
                "its folder {} does not exist (systemd's RuntimeDirectory=pptof makes /run/pptof)",
                dir.display()
            )));
        }
    }
    let l = tokio::net::UnixListener::bind(path).map_err(|e| fail(e.to_string()))?;
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(cfg.socket_mode()))
        .map_err(|e| fail(format!("cannot set mode {}: {e}", cfg.daemon.socket_mode)))?;
    if !cfg.daemon.socket_group.is_empty() {
        let gid = super::groups::group_id(&cfg.daemon.socket_group).ok_or_else(|| {
            fail(format!(
                "no group `{}` (create it: groupadd --system {})",
                cfg.daemon.socket_group, cfg.daemon.socket_group
            ))
        })?;
        std::os::unix::fs::chown(path, None, Some(gid)).map_err(|e| {
            fail(format!(
                "cannot give it to group {}: {e}",
                cfg.daemon.socket_group
            ))
        })?;
    }
    Ok(l)
}
