//! Clients over `max_clients`: answered, never cut, and never a way to lock the operator
//! out (a `status` is answered even then).

use super::ctx::{error, ok, reply_bytes, Ctx};
use super::incoming::{read_request, Incoming};
use pptof_protocol::wire::Command;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::UnixStream;

/// How many refusals may wait at once (`Ctx::refusing` counts them).
pub(super) const MAX_REFUSING: usize = 256;
/// How long a refusal waits for the client's request, and then for it to close.
const REFUSE_WAIT: std::time::Duration = std::time::Duration::from_secs(1);

/// A client over `max_clients`: its first request is read (for up to a second), a `status`
/// is answered, so an operator is never locked out, and anything else gets "busy" with its
/// id. The request is read before the reply is written and the socket is closed only once
/// the client has closed (or a second has passed), so a client that writes its request
/// after the accept never meets a closed socket instead of its answer.
pub(super) async fn refuse(stream: UnixStream, ctx: Arc<Ctx>) {
    let (mut rd, mut wr) = stream.into_split();
    let busy = |id| {
        error(
            id,
            "busy",
            format!(
                "the daemon serves at most {} clients (status is answered even so)",
                ctx.max_clients
            ),
        )
    };
    let read = read_request(&mut rd, None, REFUSE_WAIT);
    let reply = match tokio::time::timeout(REFUSE_WAIT, read).await {
        Ok(Ok(Incoming::Request {
            id,
            request: Ok(req),
        })) if matches!(req.command, Command::Status) => ok(
            id,
            Some(serde_json::to_value(ctx.shared.status()).expect("status serialises")),
        ),
        Ok(Ok(Incoming::Request { id, .. })) => busy(id),
        _ => busy(0),
    };
    let _ = wr.write_all(&reply_bytes(&reply)).await;
    let _ = wr.shutdown().await;
    let mut sink = [0u8; 512];
    let _ = tokio::time::timeout(REFUSE_WAIT, async {
        while matches!(rd.read(&mut sink).await, Ok(n) if n > 0) {}
    })
    .await;
    ctx.refusing.fetch_sub(1, Ordering::Relaxed);
}
