//! systemd's readiness protocol (sd_notify(3)): datagrams such as `READY=1`, `WATCHDOG=1`,
//! `STOPPING=1` and `STATUS=...` sent to the socket named by `$NOTIFY_SOCKET` (a path, or
//! an abstract name written with a leading `@`). Without `$NOTIFY_SOCKET` nothing is sent.

use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::time::Duration;

/// Where notifications go, if anywhere.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    Path(PathBuf),
    Abstract(Vec<u8>),
}

/// The notifier of this process.
#[derive(Debug, Clone)]
pub struct Notifier {
    target: Option<Target>,
    watchdog: Option<Duration>,
}

impl Notifier {
    /// From `$NOTIFY_SOCKET` and `$WATCHDOG_USEC` (honouring `$WATCHDOG_PID`).
    pub fn from_env() -> Notifier {
        let target = std::env::var_os("NOTIFY_SOCKET").and_then(|s| {
            let b = s.into_encoded_bytes();
            match b.first() {
                None => None,
                Some(b'@') => Some(Target::Abstract(b[1..].to_vec())),
                Some(_) => Some(Target::Path(PathBuf::from(
                    String::from_utf8_lossy(&b).into_owned(),
                ))),
            }
        });
        let for_us = std::env::var("WATCHDOG_PID")
            .ok()
            .and_then(|p| p.parse::<u32>().ok())
            .is_none_or(|p| p == std::process::id());
        let watchdog = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|u| u.parse::<u64>().ok())
            .filter(|&u| u > 0 && for_us)
            .map(Duration::from_micros);
        Notifier { target, watchdog }
    }

    /// A notifier that sends nothing.
    pub fn none() -> Notifier {
        Notifier {
            target: None,
            watchdog: None,
        }
    }

    /// How often to send `WATCHDOG=1`: half the watchdog interval, if one is set.
    pub fn watchdog_period(&self) -> Option<Duration> {
        self.watchdog.map(|w| w / 2)
    }

    /// Send one notification (newline-separated assignments); errors are returned but a
    /// daemon should only log them: a missing systemd never stops the camera.
    pub fn notify(&self, state: &str) -> std::io::Result<()> {
        let Some(t) = &self.target else {
            return Ok(());
        };
        let sock = UnixDatagram::unbound()?;
        match t {
            Target::Path(p) => sock.send_to(state.as_bytes(), p).map(|_| ()),
            Target::Abstract(name) => {
                use std::os::linux::net::SocketAddrExt;
                let addr = std::os::unix::net::SocketAddr::from_abstract_name(name)?;
                sock.send_to_addr(state.as_bytes(), &addr).map(|_| ())
            }
        }
    }
}
