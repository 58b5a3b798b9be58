//! Clients over `max_clients`: answered, never cut, and never a way to lock the operator
//! out (a `status` is answered even then).

use super::server::{error, ok, reply_bytes, Ctx};
use pptof_protocol::wire::{self, Command, Kind, Prelude, Request};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::unix::OwnedReadHalf;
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
    let reply = match tokio::time::timeout(REFUSE_WAIT, read_request(&mut rd)).await {
        Ok(Ok((id, Ok(req)))) if matches!(req.command, Command::Status) => ok(
            id,
            Some(serde_json::to_value(ctx.shared.status()).expect("status serialises")),
        ),
        Ok(Ok((id, _))) => busy(id),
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

/// One whole request from `rd`: its id and the request, or why it is not one. Err when
/// the stream ends or is not a request at all.
async fn read_request(rd: &mut OwnedReadHalf) -> Result<(u64, Result<Request, String>), ()> {
    let mut pre = [0u8; wire::PRELUDE_LEN];
    rd.read_exact(&mut pre).await.map_err(|_| ())?;
    let p = Prelude::parse(&pre, 0).map_err(|_| ())?;
    if p.kind != Kind::Request {
        return Err(());
    }
    let mut header = vec![0u8; p.header_len as usize];
    rd.read_exact(&mut header).await.map_err(|_| ())?;
    let value = wire::parse_header(&header).map_err(|_| ())?;
    let id = value.get("id").and_then(|v| v.as_u64()).unwrap_or(0);
    Ok((id, Request::parse(value).map_err(|e| e.to_string())))
}
