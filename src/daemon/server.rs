//! The control and data socket (docs/socket-protocol.md): the accept loop. Each client
//! gets a session (`session.rs`: its reader parses requests, its writer sends replies
//! and the frames subscribed to); a client over `max_clients` gets a
//! refusal (`refuse.rs`). Frames reach the writers through a bounded broadcast ring: a
//! client that reads too slowly loses the oldest frames, is told how many, and never holds
//! up the others or the acquisition.

use super::ctx::Ctx;
use super::refuse::{refuse, MAX_REFUSING};
use super::session::Session;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use tokio::net::UnixListener;
use tokio::sync::watch;

/// Accept clients until `stop` turns true.
pub async fn serve(listener: UnixListener, ctx: Arc<Ctx>, mut stop: watch::Receiver<bool>) {
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            r = listener.accept() => match r {
                Ok((stream, _)) => {
                    let c = &ctx.shared.counters;
                    if c.clients.load(Ordering::Relaxed) >= ctx.max_clients {
                        // Refusals wait a little for the client's request; past a bound
                        // on their number the socket just closes.
                        if ctx.refusing.fetch_add(1, Ordering::Relaxed) < MAX_REFUSING {
                            tokio::spawn(refuse(stream, ctx.clone()));
                        } else {
                            ctx.refusing.fetch_sub(1, Ordering::Relaxed);
                        }
                        continue;
                    }
                    c.clients.fetch_add(1, Ordering::Relaxed);
                    c.clients_total.fetch_add(1, Ordering::Relaxed);
                    let (ctx, stop) = (ctx.clone(), stop.clone());
                    tokio::spawn(async move {
                        Session::run(stream, ctx.clone(), stop).await;
                        ctx.shared.counters.clients.fetch_sub(1, Ordering::Relaxed);
                    });
                }
                Err(e) => {
                    tracing::warn!("accept: {e}");
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                }
            }
        }
    }
}
