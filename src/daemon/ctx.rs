//! What every client task shares ([`Ctx`]), what a client subscribed to ([`Sub`]) and the
//! replies they build: below the
//! sessions, the refusals and the commands, so none of them imports another's module.

use super::acquire::{Control, Handoff};
use super::state::Shared;
use crate::stage::{DepthOutput, Wanted};
use crossbeam_channel::Sender;
use pptof_protocol::wire::{self, ErrorBody, Kind, Reply};
use std::sync::Arc;
use tokio::sync::broadcast;

/// What every client task needs.
pub struct Ctx {
    pub shared: Arc<Shared>,
    pub control: Sender<Control>,
    pub frames: broadcast::Sender<Arc<DepthOutput>>,
    pub raw: broadcast::Sender<Arc<Handoff>>,
    pub max_clients: usize,
    /// The memory a sweep loaded through the socket must fit.
    pub budget: super::sweeps::Budget,
    /// How long a client without a subscription may go without a complete request.
    pub idle: std::time::Duration,
    /// The camera's frame rate, Hz (an exposure must fit in one frame).
    pub frame_rate_hz: f64,
    /// What the camera allows a target sweep's plan.
    pub plan_camera: super::target::PlanCamera,
    /// The sample delays that can see the depth range of interest (s), if one is set.
    pub window_s: Option<(f64, f64)>,
    /// Refusals of clients over `max_clients` in progress (`super::refuse`).
    pub refusing: std::sync::atomic::AtomicUsize,
}

impl Ctx {
    /// The depth stage and its setup now (the setup's reference empty while uncalibrated).
    pub fn current(&self) -> Arc<super::calibration::Current> {
        self.shared
            .calibration
            .get()
            .expect("the daemon serves once its stage is prepared")
    }

    /// The depth stage now; `None` while uncalibrated.
    pub fn stage(&self) -> Option<Arc<crate::stage::Stage>> {
        self.shared.calibration.get().and_then(|c| c.stage.clone())
    }
}

/// What a client subscribed to.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(super) struct Sub {
    pub(super) wanted: Wanted,
    pub(super) raw: bool,
}

impl Sub {
    /// Whether it asks for anything.
    pub(super) fn any(self) -> bool {
        self.raw || self.wanted.iter().any(|&w| w)
    }
}

/// A reply as one message.
pub(super) fn reply_bytes(r: &Reply) -> Vec<u8> {
    wire::encode(Kind::Reply, r, &[])
}

/// A refused request: its id, the kind of refusal and what to do.
pub(super) fn error(id: u64, kind: &str, message: String) -> Reply {
    Reply {
        id,
        ok: false,
        error: Some(ErrorBody {
            kind: kind.into(),
            message,
        }),
        result: None,
    }
}

/// A successful reply, with the command's result if it has one.
pub(super) fn ok(id: u64, result: Option<serde_json::Value>) -> Reply {
    Reply {
        id,
        ok: true,
        error: None,
        result,
    }
}
