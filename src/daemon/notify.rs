//! systemd's readiness protocol (sd_notify(3)) through the `sd-notify` crate: `READY=1`,
//! `WATCHDOG=1`, `STOPPING=1` and `STATUS=...` sent to the socket named by
//! `$NOTIFY_SOCKET`. Without `$NOTIFY_SOCKET` nothing is sent; a daemon started in process
//! by a test sends nothing either (`Notifier::none`).

pub use sd_notify::NotifyState;
use std::time::Duration;

/// The notifier of this process.
#[derive(Debug, Clone)]
pub struct Notifier {
    enabled: bool,
    watchdog: Option<Duration>,
}

impl Notifier {
    /// From `$NOTIFY_SOCKET` and `$WATCHDOG_USEC` (honouring `$WATCHDOG_PID`).
    pub fn from_env() -> Notifier {
        Notifier {
            enabled: true,
            watchdog: sd_notify::watchdog_enabled().filter(|w| !w.is_zero()),
        }
    }

    /// A notifier that sends nothing.
    pub fn none() -> Notifier {
        Notifier {
            enabled: false,
            watchdog: None,
        }
    }

    /// How often to send `WATCHDOG=1`, if a watchdog is set: a quarter of its interval, so
    /// that two notifications are never half the interval apart even when the timer
    /// fires late (sd_watchdog_enabled(3) asks for at least every half).
    pub fn watchdog_period(&self) -> Option<Duration> {
        self.watchdog.map(|w| w / 4)
    }

    /// Send one notification; errors are returned but a daemon should only log them: a
    /// missing systemd never stops the camera.
    pub fn notify(&self, state: &[NotifyState]) -> std::io::Result<()> {
        if !self.enabled {
            return Ok(());
        }
        sd_notify::notify(state)
    }
}
