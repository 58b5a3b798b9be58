//! The viewer's connections: an HTTP/1 server over hyper whose every connection is bounded
//! in time and in number, so that slow or idle clients cannot lock the page out.
//! - A request's head must arrive within [`DEADLINE`] (hyper's header timeout; a body is
//!   read under the same deadline by the handler that reads one).
//! - At most [`MAX_CONNECTIONS`] are open. A new one is always taken: at the cap, the
//!   oldest connection that never completed a request is closed for it (a half-sent
//!   request, a probe), else the oldest idle one (a keep-alive between requests); only
//!   when every one is busy answering is the new one closed. The page's own connections
//!   have completed requests, so a flood of half-sent ones cannot push them out.
//! - The descriptors in use stay at the cap plus the listener's: a process limit of 256
//!   is never reached however many clients knock.

use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::net::TcpListener;

/// How long a client may take to send a request's head (and a handler its body).
pub const DEADLINE: Duration = Duration::from_secs(10);

/// Most connections open at once.
pub const MAX_CONNECTIONS: usize = 64;

/// One open connection, as the eviction rule sees it.
#[derive(Default)]
struct Entry {
    /// Requests whose head was read on it.
    requests: AtomicU64,
    /// Whether it is answering one now.
    busy: AtomicBool,
    /// Closes it (dropping the connection future).
    close: tokio::sync::Notify,
}

/// The open connections by the order they were accepted.
#[derive(Default)]
struct Table {
    next: u64,
    open: BTreeMap<u64, Arc<Entry>>,
}

impl Table {
    /// Make room for one more: the connection to close (already taken out of the table),
    /// `Err(())` if every open one is busy.
    fn make_room(&mut self) -> Result<Option<Arc<Entry>>, ()> {
        if self.open.len() < MAX_CONNECTIONS {
            return Ok(None);
        }
        let idle = |e: &Entry| !e.busy.load(Ordering::Acquire);
        let victim = self
            .open
            .iter()
            .find(|(_, e)| idle(e) && e.requests.load(Ordering::Acquire) == 0)
            .or_else(|| self.open.iter().find(|(_, e)| idle(e)))
            .map(|(&k, _)| k)
            .ok_or(())?;
        Ok(self.open.remove(&victim))
    }
}

fn lock(t: &Mutex<Table>) -> std::sync::MutexGuard<'_, Table> {
    t.lock().unwrap_or_else(|p| p.into_inner())
}

/// Serve `router` on `listener` until `shutdown` completes.
pub async fn serve(
    listener: TcpListener,
    router: axum::Router,
    shutdown: impl std::future::Future<Output = ()>,
) {
    let table = Arc::new(Mutex::new(Table::default()));
    tokio::pin!(shutdown);
    loop {
        let stream = tokio::select! {
            _ = &mut shutdown => return,
            r = listener.accept() => match r {
                Ok((s, _)) => s,
                Err(e) => {
                    // Out of descriptors (another process's doing) or a connection reset
                    // before it was taken: wait a little, never spin.
                    tracing::debug!("viewer: accept: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        let (id, entry) = {
            let mut t = lock(&table);
            match t.make_room() {
                Ok(Some(victim)) => victim.close.notify_one(),
                Ok(None) => {}
                Err(()) => {
                    drop(stream);
                    continue;
                }
            }
            let id = t.next;
            t.next += 1;
            let entry = Arc::new(Entry::default());
            t.open.insert(id, entry.clone());
            (id, entry)
        };
        let svc = TowerToHyperService::new(router.clone());
        let table = table.clone();
        tokio::spawn(async move {
            let track = entry.clone();
            let service = hyper::service::service_fn(move |req: hyper::Request<Incoming>| {
                track.requests.fetch_add(1, Ordering::AcqRel);
                track.busy.store(true, Ordering::Release);
                let answer = hyper::service::Service::call(&svc, req);
                let track = track.clone();
                async move {
                    let r = answer.await;
                    track.busy.store(false, Ordering::Release);
                    r
                }
            });
            let conn = hyper::server::conn::http1::Builder::new()
                .timer(TokioTimer::new())
                .header_read_timeout(DEADLINE)
                .serve_connection(TokioIo::new(stream), service);
            tokio::select! {
                r = conn => {
                    if let Err(e) = r {
                        tracing::debug!("viewer: connection: {e}");
                    }
                }
                _ = entry.close.notified() => {}
            }
            lock(&table).open.remove(&id);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(requests: u64, busy: bool) -> Arc<Entry> {
        let e = Entry::default();
        e.requests.store(requests, Ordering::Relaxed);
        e.busy.store(busy, Ordering::Relaxed);
        Arc::new(e)
    }

    fn table(entries: impl IntoIterator<Item = Arc<Entry>>) -> Table {
        let mut t = Table::default();
        for e in entries {
            t.open.insert(t.next, e);
            t.next += 1;
        }
        t
    }

    #[test]
    fn below_the_cap_nothing_is_closed() {
        let mut t = table((0..MAX_CONNECTIONS - 1).map(|_| entry(0, false)));
        assert!(matches!(t.make_room(), Ok(None)));
        assert_eq!(t.open.len(), MAX_CONNECTIONS - 1);
    }

    #[test]
    fn at_the_cap_the_oldest_that_never_asked_goes_first() {
        // The page's keep-alive connections (1 request each) come first, then silent ones.
        let mut t = table(
            (0..4)
                .map(|_| entry(3, false))
                .chain((0..MAX_CONNECTIONS - 4).map(|_| entry(0, false))),
        );
        let v = t.make_room().unwrap().unwrap();
        assert_eq!(v.requests.load(Ordering::Relaxed), 0);
        assert!(!t.open.contains_key(&4) && t.open.contains_key(&0));
    }

    #[test]
    fn then_the_oldest_idle_and_never_a_busy_one() {
        let mut t = table(
            std::iter::once(entry(1, true))
                .chain(std::iter::once(entry(2, false)))
                .chain((0..MAX_CONNECTIONS - 2).map(|_| entry(5, true))),
        );
        let v = t.make_room().unwrap().unwrap();
        assert_eq!(v.requests.load(Ordering::Relaxed), 2);
        assert!(t.open.contains_key(&0) && !t.open.contains_key(&1));
        let mut busy = table((0..MAX_CONNECTIONS).map(|_| entry(1, true)));
        assert!(busy.make_room().is_err());
        assert_eq!(busy.open.len(), MAX_CONNECTIONS);
    }
}
