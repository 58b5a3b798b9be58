//! A client's next request off the socket: the one reader of a request's frame, which a
//! session and a refusal share. The framing itself is the protocol crate's
//! ([`Prelude::parse_request`], [`Request::from_header`]); this adds only the reads and their
//! deadlines.

use pptof_protocol::wire::{Prelude, Request, WireError, PRELUDE_LEN};
use std::time::Duration;
use tokio::io::AsyncReadExt;
use tokio::net::unix::OwnedReadHalf;

/// A request frame read whole.
#[derive(Debug)]
pub(super) enum Incoming {
    /// Its id (0 where it has none) and the request, or why the header is not one.
    Request {
        id: u64,
        request: Result<Request, String>,
    },
    /// The header is not JSON. The framing held, so the connection may go on.
    BadHeader(WireError),
}

/// Why no request could be read, each ending the connection.
#[derive(Debug)]
pub(super) enum Unreadable {
    /// The stream ended (or failed) before a whole request.
    Closed,
    /// The prelude is not a request's (garbage, another kind, a payload, too large).
    Framing(WireError),
    /// A deadline passed: why, in words.
    Idle(&'static str),
}

/// Read one request: its prelude within `prelude_wait` (None: as long as it takes), then
/// its header within `header_wait` of the prelude.
pub(super) async fn read_request(
    rd: &mut OwnedReadHalf,
    prelude_wait: Option<Duration>,
    header_wait: Duration,
) -> Result<Incoming, Unreadable> {
    let mut pre = [0u8; PRELUDE_LEN];
    let got = match prelude_wait {
        None => rd.read_exact(&mut pre).await,
        Some(limit) => match tokio::time::timeout(limit, rd.read_exact(&mut pre)).await {
            Ok(r) => r,
            Err(_) => return Err(Unreadable::Idle("no request without a subscription")),
        },
    };
    got.map_err(|_| Unreadable::Closed)?;
    let p = Prelude::parse_request(&pre).map_err(Unreadable::Framing)?;
    let mut header = vec![0u8; p.header_len as usize];
    match tokio::time::timeout(header_wait, rd.read_exact(&mut header)).await {
        Ok(Ok(_)) => {}
        Ok(Err(_)) => return Err(Unreadable::Closed),
        Err(_) => {
            return Err(Unreadable::Idle(
                "a request's header did not follow its prelude",
            ))
        }
    }
    Ok(match Request::from_header(&header) {
        Ok((id, request)) => Incoming::Request { id, request },
        Err(e) => Incoming::BadHeader(e),
    })
}
