//! The wall clock that stamps depth frames: nanoseconds since the Unix epoch, the unit of
//! every `*_ns` field of the socket protocol.

use std::time::{SystemTime, UNIX_EPOCH};

/// Nanoseconds since the Unix epoch (0 if the system clock is set before it).
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}
