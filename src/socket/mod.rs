//! Both ends of the daemon's Unix-socket protocol (docs/socket-protocol.md): `wire`, the
//! format (messages, headers, limits), and `client`, the blocking client the `pptof` tool
//! and the tests use.
//!
//! **Imports:** `wire` is a format and imports nothing of this crate (the stage encodes
//! frames with it, the daemon serves it). `client` stands above the daemon: it may import
//! the daemon's status types and the stage's setup, which is what the daemon sends.

pub mod client;
pub mod wire;
