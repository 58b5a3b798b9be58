//! Logs through `tracing`: to journald when running under systemd (`$JOURNAL_STREAM` names
//! the journal's stream on stderr), as text on stderr otherwise.

use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

/// Install the process's subscriber at `level` (error, warn, info, debug, trace).
pub fn init(level: &str) {
    let level: tracing::Level = level.parse().unwrap_or(tracing::Level::INFO);
    let filter = tracing_subscriber::filter::LevelFilter::from_level(level);
    if std::env::var_os("JOURNAL_STREAM").is_some() {
        if let Ok(j) = tracing_journald::layer() {
            let _ = tracing_subscriber::registry()
                .with(filter)
                .with(j)
                .try_init();
            return;
        }
    }
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(
            tracing_subscriber::fmt::layer()
                .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
                .with_writer(std::io::stderr),
        )
        .try_init();
}

/// Client-supplied text (sweep names, file names) as it may go into a log line: control
/// characters (a newline that would forge a line, an escape that would recolour a
/// terminal) written as Rust escapes, and anything over 200 characters cut with `…`.
pub fn clean(text: &str) -> String {
    const MAX: usize = 200;
    let mut out = String::with_capacity(text.len().min(MAX + 8));
    for (n, c) in text.chars().enumerate() {
        if n == MAX {
            out.push('…');
            break;
        }
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// The rate limits of one daemon's repeatable log lines (each daemon its own, so two
/// daemons in one test process never silence each other).
#[derive(Debug, Default)]
pub struct LogLimits {
    /// "sweep started"
    pub started: Repeats,
    /// "sweep finished"
    pub finished: Repeats,
    /// "loaded sweeps ..."
    pub loaded: Repeats,
    /// "target sweep planned"
    pub planned: Repeats,
}

/// A rate limit on one log line that clients can make the daemon repeat (a sweep started,
/// sweeps loaded): at most [`Repeats::BURST`] lines per [`Repeats::WINDOW_MS`]; the first
/// line after a quiet window says how many were left out.
#[derive(Debug, Default)]
pub struct Repeats {
    window_start_ms: std::sync::atomic::AtomicU64,
    in_window: std::sync::atomic::AtomicU32,
    suppressed: std::sync::atomic::AtomicU64,
}

impl Repeats {
    pub const BURST: u32 = 10;
    pub const WINDOW_MS: u64 = 10_000;

    pub const fn new() -> Repeats {
        Repeats {
            window_start_ms: std::sync::atomic::AtomicU64::new(0),
            in_window: std::sync::atomic::AtomicU32::new(0),
            suppressed: std::sync::atomic::AtomicU64::new(0),
        }
    }

    /// Whether to log at `now_ms` (any monotonic clock in ms): `Some(n)` with the lines
    /// left out before this one, `None` to leave this one out.
    pub fn allow(&self, now_ms: u64) -> Option<u64> {
        use std::sync::atomic::Ordering::Relaxed;
        let start = self.window_start_ms.load(Relaxed);
        if now_ms.saturating_sub(start) >= Self::WINDOW_MS || start == 0 {
            self.window_start_ms.store(now_ms.max(1), Relaxed);
            self.in_window.store(0, Relaxed);
        }
        if self.in_window.fetch_add(1, Relaxed) < Self::BURST {
            Some(self.suppressed.swap(0, Relaxed))
        } else {
            self.suppressed.fetch_add(1, Relaxed);
            None
        }
    }
}

/// Milliseconds since the process's first call: the clock [`Repeats`] is given.
pub fn now_ms() -> u64 {
    static START: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
    START
        .get_or_init(std::time::Instant::now)
        .elapsed()
        .as_millis() as u64
        + 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn client_text_cannot_forge_a_log_line() {
        assert_eq!(clean("a\nb\r\x1b[31m"), "a\\nb\\r\\u{1b}[31m");
        assert_eq!(clean("lifimax-16"), "lifimax-16");
        let long = "x".repeat(1000);
        assert_eq!(clean(&long).chars().count(), 201);
    }

    #[test]
    fn repeats_are_rate_limited_and_counted() {
        let r = Repeats::new();
        let logged: Vec<Option<u64>> = (0..25).map(|k| r.allow(1000 + k)).collect();
        assert_eq!(logged.iter().filter(|l| l.is_some()).count(), 10);
        assert!(logged[..10].iter().all(|&l| l == Some(0)));
        // After the window, the first line says how many were left out.
        assert_eq!(r.allow(1000 + Repeats::WINDOW_MS + 30), Some(15));
        assert_eq!(r.allow(1000 + Repeats::WINDOW_MS + 31), Some(0));
    }
}
