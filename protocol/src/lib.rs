//! pptof-protocol: the socket protocol between `pptofd` and its clients
//! (docs/socket-protocol.md), above `pptof-base` and below both the daemon and the client.
//!
//! `wire` is the framing (one codec for every reader: the daemon's sessions, its refusals
//! and the client) and the messages; `status`, `setup` and `camera_info` are what the
//! `status` and `setup` commands return, as wire types: the daemon builds them from its own
//! state, a client reads them without linking the daemon.

pub mod camera_info;
pub mod setup;
pub mod status;
pub mod wire;
