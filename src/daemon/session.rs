//! One client's session: a reader task that parses its requests and answers them
//! ([`super::commands`]), and the [`Session`] that writes the replies and the frames it
//! subscribed to, in order, on the one socket.
//!
//! | part | takes from | gives to | may block on |
//! |---|---|---|---|
//! | the reader (`read_requests`) | the socket's read half | `replies` (mpsc, 16), `subs` (watch) | the socket, with the idle timeout |
//! | [`Session::run`] | `replies`, `subs`, the `frames` and `raw` rings, `stop` | the socket's write half | the socket (a slow reader loses ring frames, never blocks the rings) |

use super::acquire::Handoff;
use super::ctx::{error, reply_bytes, Ctx, Sub};
use super::incoming::{read_request, Incoming, Unreadable};
use super::lag;
use super::state::Shared;
use crate::stage::DepthOutput;
use pptof_protocol::wire::{self, Event, Kind, Prelude};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use tokio::io::AsyncWriteExt;
use tokio::net::unix::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::UnixStream;
use tokio::sync::{broadcast, mpsc, watch};

/// The writing side of one client: its socket, what it subscribed to, its positions in the
/// frame rings, its drops and the buffers its messages are encoded into.
pub(super) struct Session {
    ctx: Arc<Ctx>,
    wr: OwnedWriteHalf,
    sub: Sub,
    frames: Option<broadcast::Receiver<Arc<DepthOutput>>>,
    raws: Option<broadcast::Receiver<Arc<Handoff>>>,
    /// This client's positions in the two rings, while it subscribes.
    frame_lag: Option<Arc<lag::LagState>>,
    raw_lag: Option<Arc<lag::LagState>>,
    /// Frames (depth or raw) this client lost by reading too slowly.
    drops: u64,
    buf: Vec<u8>,
    converted: Vec<u8>,
    send_buffer: usize,
}

impl Session {
    /// Serve one client until it leaves, breaks the framing or the daemon stops.
    pub(super) async fn run(stream: UnixStream, ctx: Arc<Ctx>, mut stop: watch::Receiver<bool>) {
        let (rd, wr) = stream.into_split();
        let (reply_tx, mut replies) = mpsc::channel::<Vec<u8>>(16);
        let (sub_tx, mut subs) = watch::channel(Sub::default());
        let reader = tokio::spawn(read_requests(rd, ctx.clone(), reply_tx, sub_tx));
        let mut s = Session {
            ctx,
            wr,
            sub: Sub::default(),
            frames: None,
            raws: None,
            frame_lag: None,
            raw_lag: None,
            drops: 0,
            buf: Vec::new(),
            converted: Vec::new(),
            send_buffer: 0,
        };
        let mut reading = true;
        loop {
            let ok = tokio::select! {
                _ = stop.changed() => {
                    let _ = s.event(&Event::ShuttingDown).await;
                    break;
                }
                r = replies.recv(), if reading => match r {
                    Some(bytes) => s.wr.write_all(&bytes).await.is_ok(),
                    // The client half-closed: nothing more to answer. A subscriber stays
                    // subscribed (a reader that only listens may close its sending side).
                    // The subscription is the latest one asked for, which this loop may
                    // not have taken in yet (its change is still pending in `subs`).
                    None => {
                        reading = false;
                        subs.borrow().any()
                    }
                },
                Ok(()) = subs.changed() => {
                    let new = *subs.borrow_and_update();
                    s.subscribe(new).await
                }
                f = recv_opt(&mut s.frames) => match f {
                    Ok(f) => s.frame(&f).await,
                    Err(broadcast::error::RecvError::Lagged(n)) => s.lagged(n, false).await,
                    Err(broadcast::error::RecvError::Closed) => { s.frames = None; true }
                },
                r = recv_opt(&mut s.raws) => match r {
                    Ok(h) => s.raw(&h).await,
                    Err(broadcast::error::RecvError::Lagged(n)) => s.lagged(n, true).await,
                    Err(broadcast::error::RecvError::Closed) => { s.raws = None; true }
                },
            };
            if !ok {
                break;
            }
        }
        reader.abort();
        count(&s.ctx.shared, s.sub, -1);
    }

    /// Take a new subscription: the counts the other stages read, the rings' receivers,
    /// and for a new raw subscriber the setup first (so it can reprocess what follows).
    async fn subscribe(&mut self, new: Sub) -> bool {
        let ctx = self.ctx.clone();
        count(&ctx.shared, self.sub, -1);
        count(&ctx.shared, new, 1);
        (self.frames, self.frame_lag) = if new.wanted.iter().any(|&w| w) {
            let (rx, lag) = ctx.shared.frame_ring.subscribe(|| ctx.frames.subscribe());
            (Some(rx), Some(lag))
        } else {
            (None, None)
        };
        let mut ok = true;
        if new.raw && !self.sub.raw {
            let (rx, lag) = ctx.shared.raw_ring.subscribe(|| ctx.raw.subscribe());
            self.raws = Some(rx);
            self.raw_lag = Some(lag);
            let setup = wire::encode(Kind::Setup, &ctx.current().setup, &[]);
            ok = self.wr.write_all(&setup).await.is_ok();
        } else if !new.raw {
            self.raws = None;
            self.raw_lag = None;
        }
        self.sub = new;
        ok
    }

    /// Send one depth frame with the outputs subscribed to: the header from this client's
    /// buffer, the arrays straight from the shared frame (no copy on little-endian
    /// machines).
    async fn frame(&mut self, f: &DepthOutput) -> bool {
        if let Some(l) = &self.frame_lag {
            lag::received(l);
        }
        // Processed before this client asked for the z-depth (the geometry runs only for
        // its subscribers): its first frame is the next sweep's.
        if self.sub.wanted[0] && f.depth_left_out {
            return true;
        }
        self.buf.clear();
        let parts = f.encode_header(&self.sub.wanted, self.drops, &mut self.buf);
        let len = self.buf.len() + parts.iter().flatten().map(|p| p.len()).sum::<usize>();
        if len > self.send_buffer {
            grow_send_buffer(&self.wr, len);
            self.send_buffer = len;
        }
        let mut ok = self.wr.write_all(&self.buf).await.is_ok();
        for p in parts.iter().flatten() {
            ok = ok
                && self
                    .wr
                    .write_all(p.bytes(&mut self.converted))
                    .await
                    .is_ok();
        }
        if let Some(t) = f.completed {
            let ms = t.elapsed().as_secs_f64() * 1e3;
            self.ctx.shared.live().latencies.delivery.push(ms);
        }
        ok
    }

    /// Send one raw sweep.
    async fn raw(&mut self, h: &Handoff) -> bool {
        if let Some(l) = &self.raw_lag {
            lag::received(l);
        }
        self.buf.clear();
        encode_raw(h, &self.ctx.shared, &mut self.buf);
        self.wr.write_all(&self.buf).await.is_ok()
    }

    /// This client fell `n` messages behind in a ring (the raw one with `raw`): counted,
    /// and told.
    async fn lagged(&mut self, n: u64, raw: bool) -> bool {
        self.drops += n;
        let position = if raw { &self.raw_lag } else { &self.frame_lag };
        if let Some(l) = position {
            lag::lagged(l, n, &self.ctx.shared.counters.client_drops);
        }
        let total = self.drops;
        self.event(&Event::Dropped { frames: n, total })
            .await
            .is_ok()
    }

    async fn event(&mut self, e: &Event) -> std::io::Result<()> {
        self.wr.write_all(&wire::encode(Kind::Event, e, &[])).await
    }
}

async fn recv_opt<T: Clone>(
    rx: &mut Option<broadcast::Receiver<T>>,
) -> Result<T, broadcast::error::RecvError> {
    match rx {
        Some(r) => r.recv().await,
        None => std::future::pending().await,
    }
}

/// Parse a client's requests until it leaves or sends something that breaks the framing;
/// each answered through `replies`, a subscription changed through `subs`.
async fn read_requests(
    mut rd: OwnedReadHalf,
    ctx: Arc<Ctx>,
    replies: mpsc::Sender<Vec<u8>>,
    subs: watch::Sender<Sub>,
) {
    let bad_messages = &ctx.shared.counters.bad_messages;
    // A message that breaks the protocol: counted, logged, answered.
    let bad = |e: pptof_protocol::wire::WireError| {
        bad_messages.fetch_add(1, Ordering::Relaxed);
        tracing::debug!("client: bad message: {e}");
        error(0, "bad_message", e.to_string())
    };
    loop {
        // A client that holds a slot without a subscription must keep asking: past the
        // idle timeout it is told so and let go. A prelude then silence would hold the
        // slot too.
        let prelude_wait = (!subs.borrow().any()).then_some(ctx.idle);
        let reply = match read_request(&mut rd, prelude_wait, ctx.idle).await {
            Ok(Incoming::Request {
                request: Ok(req), ..
            }) => super::commands::handle(&ctx, req, &subs),
            Ok(Incoming::Request {
                id,
                request: Err(e),
            }) => {
                bad_messages.fetch_add(1, Ordering::Relaxed);
                error(id, "bad_request", format!("{e}; commands: status, start, stop, load_sweep, set_exposure, subscribe, unsubscribe, setup, set_reference, set_noise"))
            }
            // A header that is not JSON is answered; the framing holds, so the client
            // may go on.
            Ok(Incoming::BadHeader(e)) => bad(e),
            Err(Unreadable::Closed) => return,
            Err(Unreadable::Framing(e)) => {
                let _ = replies.send(reply_bytes(&bad(e))).await;
                return;
            }
            Err(Unreadable::Idle(why)) => {
                let msg = format!("{why} in {:.1} s: closing", ctx.idle.as_secs_f64());
                let _ = replies.send(reply_bytes(&error(0, "idle", msg))).await;
                return;
            }
        };
        if replies.send(reply_bytes(&reply)).await.is_err() {
            return;
        }
    }
}

/// Count a subscription in or out of the counts the other stages read: clients wanting
/// any depth output (the stage estimates only for them), the z-depth (the geometry runs
/// only for them) and raw sweeps.
fn count(shared: &Shared, s: Sub, delta: isize) {
    let add = |c: &std::sync::atomic::AtomicUsize| {
        if delta > 0 {
            c.fetch_add(1, Ordering::Relaxed);
        } else {
            c.fetch_sub(1, Ordering::Relaxed);
        }
    };
    if s.wanted[0] {
        add(&shared.subscribers.depth);
    }
    if s.wanted.iter().any(|&w| w) {
        add(&shared.subscribers.frames);
    }
    if s.raw {
        add(&shared.subscribers.raw);
    }
}

/// Most a client's socket may hold in the kernel, bytes: one 640x240 frame with every
/// output is 2.6 MB. The kernel caps it at net.core.wmem_max.
const MAX_SEND_BUFFER: usize = 4 << 20;

/// Let the kernel hold a whole message of `len` bytes for the client (up to
/// [`MAX_SEND_BUFFER`]), so a frame is written in one go instead of in the default buffer's
/// 200 kB steps, each waiting for the client to read. A client that does not read holds
/// at most that much. A refusal only costs speed.
fn grow_send_buffer(wr: &OwnedWriteHalf, len: usize) {
    use std::os::fd::AsRawFd;
    let want = len.min(MAX_SEND_BUFFER);
    let size = want as libc::c_int;
    // SAFETY: a valid socket descriptor owned by `wr`, and a c_int option value of the
    // length given.
    let rc = unsafe {
        libc::setsockopt(
            wr.as_ref().as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_SNDBUF,
            (&size as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if rc != 0 {
        tracing::debug!("SO_SNDBUF {want}: {}", std::io::Error::last_os_error());
    }
}

/// A raw sweep as one `Kind::Raw` message: arrays `diff`, `sum` (f32 M x H x W) and
/// `saturated` (u8 H x W).
pub fn encode_raw(h: &Handoff, shared: &Shared, out: &mut Vec<u8>) {
    let r = &h.raw;
    let (m, n) = (r.delays.len(), r.width * r.height);
    let plane = vec![m, r.height, r.width];
    let arrays = vec![
        wire::ArrayInfo {
            name: "diff".into(),
            dtype: wire::DTYPE_F32.into(),
            shape: plane.clone(),
            offset: 0,
            bytes: 4 * m * n,
        },
        wire::ArrayInfo {
            name: "sum".into(),
            dtype: wire::DTYPE_F32.into(),
            shape: plane,
            offset: 4 * m * n,
            bytes: 4 * m * n,
        },
        wire::ArrayInfo {
            name: "saturated".into(),
            dtype: wire::DTYPE_U8.into(),
            shape: vec![r.height, r.width],
            offset: 8 * m * n,
            bytes: n,
        },
    ];
    let header = wire::RawHeader {
        sweep: h.sweep.clone(),
        timestamp_ns: crate::stage::clock::now_ns(),
        delays_ps: r.delays.iter().map(|d| d.0).collect(),
        sequences: r.sequences.clone(),
        width: r.width,
        height: r.height,
        frames_dropped: r.frames_dropped,
        bench_seconds: r.bench.seconds(),
        raw_frames_used: r.bench.used,
        raw_frames_discarded_settle: r.bench.discarded_settle,
        raw_frames_discarded_late: r.bench.discarded_late,
        threshold: Some(shared.threshold.clone()),
        arrays,
    };
    let hb = serde_json::to_vec(&header).expect("headers serialise");
    let payload = 8 * m * n + n;
    out.extend_from_slice(
        &Prelude {
            kind: Kind::Raw,
            header_len: hb.len() as u32,
            payload_len: payload as u32,
        }
        .to_bytes(),
    );
    out.extend_from_slice(&hb);
    out.reserve(payload);
    for v in r.diff.iter().chain(&r.sum) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend(r.saturated.iter().map(|&s| s as u8));
}
