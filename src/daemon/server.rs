//! The control and data socket (docs/socket-protocol.md): one task per client. Its reader
//! parses requests (garbage or an oversized message: an error reply, the connection closed);
//! its writer sends replies and the frames subscribed to. Frames reach the writers through
//! a bounded broadcast ring: a client that reads too slowly loses the oldest frames, is
//! told how many, and never holds up the others or the acquisition.

use super::acquire::{Control, Handoff};
use super::lag;
use super::refuse::MAX_REFUSING;
use super::state::Shared;
use crate::stage::{parse_outputs, DepthOutput, Wanted};
use crossbeam_channel::Sender;
use pptof_protocol::wire::{self, Command, ErrorBody, Event, Kind, Prelude, Reply, Request};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::unix::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::{broadcast, mpsc, watch};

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
struct Sub {
    wanted: Wanted,
    raw: bool,
}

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
                            tokio::spawn(super::refuse::refuse(stream, ctx.clone()));
                        } else {
                            ctx.refusing.fetch_sub(1, Ordering::Relaxed);
                        }
                        continue;
                    }
                    c.clients.fetch_add(1, Ordering::Relaxed);
                    c.clients_total.fetch_add(1, Ordering::Relaxed);
                    let (ctx, stop) = (ctx.clone(), stop.clone());
                    tokio::spawn(async move {
                        client(stream, ctx.clone(), stop).await;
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

pub(super) fn reply_bytes(r: &Reply) -> Vec<u8> {
    wire::encode(Kind::Reply, r, &[])
}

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

async fn recv_opt<T: Clone>(
    rx: &mut Option<broadcast::Receiver<T>>,
) -> Result<T, broadcast::error::RecvError> {
    match rx {
        Some(r) => r.recv().await,
        None => std::future::pending().await,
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
        add(&shared.depth_subscribers);
    }
    if s.wanted.iter().any(|&w| w) {
        add(&shared.frame_subscribers);
    }
    if s.raw {
        add(&shared.raw_subscribers);
    }
}

async fn client(stream: UnixStream, ctx: Arc<Ctx>, mut stop: watch::Receiver<bool>) {
    let (rd, mut wr) = stream.into_split();
    let (reply_tx, mut replies) = mpsc::channel::<Vec<u8>>(16);
    let (sub_tx, mut subs) = watch::channel(Sub::default());
    let reader = tokio::spawn(read_loop(rd, ctx.clone(), reply_tx, sub_tx));
    let mut sub = Sub::default();
    let mut frames: Option<broadcast::Receiver<Arc<DepthOutput>>> = None;
    let mut raws: Option<broadcast::Receiver<Arc<Handoff>>> = None;
    // This client's positions in the two rings, while it subscribes.
    let mut frame_lag = None;
    let mut raw_lag = None;
    let drops_counter = &ctx.shared.counters.client_drops;
    let mut drops = 0u64;
    let mut buf = Vec::new();
    let mut converted = Vec::new();
    let mut send_buffer = 0;
    let mut reading = true;
    loop {
        let ok = tokio::select! {
            _ = stop.changed() => {
                let _ = write_event(&mut wr, &Event::ShuttingDown).await;
                break;
            }
            r = replies.recv(), if reading => match r {
                Some(bytes) => wr.write_all(&bytes).await.is_ok(),
                // The client half-closed: nothing more to answer. A subscriber stays
                // subscribed (a reader that only listens may close its sending side).
                // The subscription is the latest one asked for, which this loop may not
                // have taken in yet (its change is still pending in `subs`).
                None => {
                    reading = false;
                    let latest = *subs.borrow();
                    latest.wanted.iter().any(|&w| w) || latest.raw
                }
            },
            Ok(()) = subs.changed() => {
                let new = *subs.borrow_and_update();
                count(&ctx.shared, sub, -1);
                count(&ctx.shared, new, 1);
                (frames, frame_lag) = if new.wanted.iter().any(|&w| w) {
                    let (rx, lag) = ctx.shared.frame_ring.subscribe(|| ctx.frames.subscribe());
                    (Some(rx), Some(lag))
                } else {
                    (None, None)
                };
                let mut ok = true;
                if new.raw && !sub.raw {
                    let (rx, lag) = ctx.shared.raw_ring.subscribe(|| ctx.raw.subscribe());
                    raws = Some(rx);
                    raw_lag = Some(lag);
                    let setup = wire::encode(Kind::Setup, &ctx.current().setup, &[]);
                    ok = wr.write_all(&setup).await.is_ok();
                } else if !new.raw {
                    raws = None;
                    raw_lag = None;
                }
                sub = new;
                ok
            }
            f = recv_opt(&mut frames) => match f {
                // Processed before this client asked for the z-depth (the geometry runs
                // only for its subscribers): its first frame is the next sweep's.
                Ok(f) if sub.wanted[0] && f.depth_left_out => {
                    if let Some(l) = &frame_lag {
                        lag::received(l);
                    }
                    true
                }
                Ok(f) => {
                    if let Some(l) = &frame_lag {
                        lag::received(l);
                    }
                    // The header from the client's buffer, the arrays straight from the
                    // shared frame (no copy on little-endian machines).
                    buf.clear();
                    let parts = f.encode_header(&sub.wanted, drops, &mut buf);
                    let len = buf.len() + parts.iter().flatten().map(|p| p.len()).sum::<usize>();
                    if len > send_buffer {
                        grow_send_buffer(&wr, len);
                        send_buffer = len;
                    }
                    let mut ok = wr.write_all(&buf).await.is_ok();
                    for p in parts.iter().flatten() {
                        ok = ok && wr.write_all(p.bytes(&mut converted)).await.is_ok();
                    }
                    if let Some(t) = f.completed {
                        ctx.shared.live().latencies.delivery.push(t.elapsed().as_secs_f64() * 1e3);
                    }
                    ok
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    drops += n;
                    if let Some(l) = &frame_lag {
                        lag::lagged(l, n, drops_counter);
                    }
                    write_event(&mut wr, &Event::Dropped { frames: n, total: drops }).await.is_ok()
                }
                Err(broadcast::error::RecvError::Closed) => { frames = None; true }
            },
            r = recv_opt(&mut raws) => match r {
                Ok(h) => {
                    if let Some(l) = &raw_lag {
                        lag::received(l);
                    }
                    buf.clear();
                    encode_raw(&h, &ctx.shared, &mut buf);
                    wr.write_all(&buf).await.is_ok()
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    drops += n;
                    if let Some(l) = &raw_lag {
                        lag::lagged(l, n, drops_counter);
                    }
                    write_event(&mut wr, &Event::Dropped { frames: n, total: drops }).await.is_ok()
                }
                Err(broadcast::error::RecvError::Closed) => { raws = None; true }
            },
        };
        if !ok {
            break;
        }
    }
    reader.abort();
    count(&ctx.shared, sub, -1);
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

async fn write_event(wr: &mut OwnedWriteHalf, e: &Event) -> std::io::Result<()> {
    wr.write_all(&wire::encode(Kind::Event, e, &[])).await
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

/// Parse a client's requests until it leaves or sends something that breaks the framing.
async fn read_loop(
    mut rd: OwnedReadHalf,
    ctx: Arc<Ctx>,
    replies: mpsc::Sender<Vec<u8>>,
    subs: watch::Sender<Sub>,
) {
    loop {
        let mut pre = [0u8; wire::PRELUDE_LEN];
        // A client that holds a slot without a subscription must keep asking: past the
        // idle timeout it is told so and let go.
        let subscribed = {
            let s = *subs.borrow();
            s.raw || s.wanted.iter().any(|&w| w)
        };
        let got = if subscribed {
            rd.read_exact(&mut pre).await.map(|_| ())
        } else {
            match tokio::time::timeout(ctx.idle, rd.read_exact(&mut pre)).await {
                Ok(r) => r.map(|_| ()),
                Err(_) => {
                    let why = "no request without a subscription";
                    return idle(&replies, why, ctx.idle).await;
                }
            }
        };
        if got.is_err() {
            return;
        }
        let bad = |e: String| {
            ctx.shared
                .counters
                .bad_messages
                .fetch_add(1, Ordering::Relaxed);
            tracing::debug!("client: bad message: {e}");
            reply_bytes(&error(0, "bad_message", e))
        };
        // Requests carry no payload: the limit refuses a client's payload outright.
        let p = match Prelude::parse(&pre, 0) {
            Ok(p) if p.kind == Kind::Request => p,
            Ok(p) => {
                let _ = replies
                    .send(bad(format!(
                        "a client sends requests (kind 1), not kind {}",
                        p.kind as u8
                    )))
                    .await;
                return;
            }
            Err(e) => {
                let _ = replies.send(bad(e.to_string())).await;
                return;
            }
        };
        let mut header = vec![0u8; p.header_len as usize];
        // A prelude then silence would hold the slot too.
        match tokio::time::timeout(ctx.idle, rd.read_exact(&mut header)).await {
            Ok(Ok(_)) => {}
            Ok(Err(_)) => return,
            Err(_) => {
                let why = "a request's header did not follow its prelude";
                return idle(&replies, why, ctx.idle).await;
            }
        }
        let value = match wire::parse_header(&header) {
            Ok(v) => v,
            Err(e) => {
                if replies.send(bad(e.to_string())).await.is_err() {
                    return;
                }
                continue;
            }
        };
        let id = value.get("id").and_then(|v| v.as_u64()).unwrap_or(0);
        let reply = match Request::parse(value) {
            Ok(req) => handle(&ctx, req, &subs),
            Err(e) => {
                ctx.shared
                    .counters
                    .bad_messages
                    .fetch_add(1, Ordering::Relaxed);
                error(id, "bad_request", format!("{e}; commands: status, start, stop, load_sweep, set_exposure, subscribe, unsubscribe, setup, set_reference, set_noise"))
            }
        };
        if replies.send(reply_bytes(&reply)).await.is_err() {
            return;
        }
    }
}

/// Tell a client it is let go for idling (`why`, within `limit`).
async fn idle(replies: &mpsc::Sender<Vec<u8>>, why: &str, limit: std::time::Duration) {
    let msg = format!("{why} in {:.1} s: closing", limit.as_secs_f64());
    let _ = replies.send(reply_bytes(&error(0, "idle", msg))).await;
}

pub(super) fn ok(id: u64, result: Option<serde_json::Value>) -> Reply {
    Reply {
        id,
        ok: true,
        error: None,
        result,
    }
}

fn handle(ctx: &Ctx, req: Request, subs: &watch::Sender<Sub>) -> Reply {
    let id = req.id;
    let shared = &ctx.shared;
    let send = |c: Control, interrupt: bool| {
        if interrupt {
            shared.interrupt.store(true, Ordering::Release);
        }
        ctx.control.send(c).is_ok()
    };
    match req.command {
        Command::Status => ok(
            id,
            Some(serde_json::to_value(shared.status()).expect("status serialises")),
        ),
        Command::Start { sweep } => super::start::start(ctx, id, sweep, &send),
        Command::Stop => {
            if send(Control::Stop, true) {
                ok(id, None)
            } else {
                error(id, "shutting_down", "the acquisition has ended".into())
            }
        }
        Command::LoadSweep { toml, file } => {
            let path = std::path::Path::new(&file);
            match super::sweeps::parse_within(&toml, path, shared.max_ps, &ctx.budget) {
                Ok(sweeps) => {
                    // As at start and on SIGHUP, a sweep the depth range of interest leaves
                    // too few delays is loaded and refused when started; the reply says
                    // which, and why.
                    let outside: serde_json::Map<String, serde_json::Value> = sweeps
                        .iter()
                        .filter_map(|s| {
                            let e = s.check_window(ctx.window_s).err()?;
                            Some((s.name.clone(), e.into()))
                        })
                        .collect();
                    let names: Vec<String> = sweeps.iter().map(|s| s.name.clone()).collect();
                    let mut lib = shared.library.lock().unwrap_or_else(|p| p.into_inner());
                    for s in sweeps {
                        lib.insert(s.name.clone(), s);
                    }
                    static LOADED: super::logging::Repeats = super::logging::Repeats::new();
                    if let Some(left_out) = LOADED.allow(super::logging::now_ms()) {
                        tracing::info!(
                            file = %super::logging::clean(&file),
                            left_out,
                            "loaded sweeps {}",
                            super::logging::clean(&names.join(", "))
                        );
                    }
                    ok(
                        id,
                        Some(serde_json::json!({ "loaded": names, "outside_range": outside })),
                    )
                }
                Err(e @ super::sweeps::SweepError::TooLarge { .. }) => {
                    error(id, "too_large", e.to_string())
                }
                Err(e) => error(id, "invalid_sweep", e.to_string()),
            }
        }
        Command::SetExposure { exposure_us } => {
            let limit = (1e6 / ctx.frame_rate_hz).min(50_000.0) as u32;
            if !(1..=limit).contains(&exposure_us) {
                return error(
                    id,
                    "bad_request",
                    format!("exposure_us {exposure_us}: allowed: 1 to {limit} (at most one frame at {} Hz, and 50000)", ctx.frame_rate_hz),
                );
            }
            shared.live().exposure_set_us = Some(exposure_us);
            if send(Control::SetExposure(exposure_us), false) {
                ok(id, None)
            } else {
                error(id, "shutting_down", "the acquisition has ended".into())
            }
        }
        Command::Subscribe { outputs } => match parse_outputs(&outputs) {
            Ok((wanted, raw)) => {
                if let Some(e) = raw.then(|| raw_too_large(ctx)).flatten() {
                    return error(id, "too_large", e);
                }
                if wanted.iter().any(|&w| w) && ctx.stage().is_none() {
                    let why = shared.calibration_status().note.unwrap_or_default();
                    return error(id, "uncalibrated", why);
                }
                let _ = subs.send(Sub { wanted, raw });
                ok(id, Some(serde_json::json!({ "outputs": outputs })))
            }
            Err(e) => error(id, "bad_request", e),
        },
        Command::Unsubscribe => {
            let _ = subs.send(Sub::default());
            ok(id, None)
        }
        Command::Setup => ok(
            id,
            Some(serde_json::to_value(&ctx.current().setup).expect("setup serialises")),
        ),
        Command::SetReference {
            reference,
            depth_offset_m,
        } => tokio::task::block_in_place(|| {
            super::calibration::take(&shared.calibration, &reference, depth_offset_m)
                .map(|r| ok(id, Some(r)))
                .unwrap_or_else(|(kind, e)| error(id, kind, e))
        }),
        Command::SetNoise { noise, comment } => tokio::task::block_in_place(|| {
            let noise = crate::depth::noise::SensorNoise::from(noise);
            super::calibration::take_noise(&shared.calibration, noise, &comment)
                .map(|r| ok(id, Some(r)))
                .unwrap_or_else(|(kind, e)| error(id, kind, e))
        }),
    }
}

/// Why a raw subscription would take the running sweep over the memory budget, if it would.
fn raw_too_large(ctx: &Ctx) -> Option<String> {
    let live = ctx.shared.live();
    let name = live.sweep.clone().unwrap_or_default();
    ctx.budget
        .check_raw(&name, live.delays_ps.len())
        .err()
        .map(|e| format!("{e}; stop or change the sweep, then subscribe to raw"))
}
