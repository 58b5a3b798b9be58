//! `pptof view`: a live viewer as a local web page. The page (assets/, embedded in the
//! binary) polls this server, which follows the daemon through one subscribed client
//! ([`feed`]) and passes start/stop commands on through a connection of their own.
//!
//! Routes: `/` the page; `/api/state` the live figures, the daemon's status and the
//! latest frame's header (JSON); `/api/frame/{depth|amplitude|crlb|validity}` the latest
//! frame's array (little-endian float32 or uint8, H x W, with `x-sequence`, `x-width` and
//! `x-height` headers); `/api/points` its valid pixels as x, y, z float32 triples in the
//! camera optical frame; `POST /api/start` (JSON `{"sweep": name}` or `{}`) and
//! `POST /api/stop`. Every request must name this viewer in its Host, and every POST must
//! come from its own page ([`guard`]); connections are bounded in time and number
//! ([`conns`]).

mod conns;
mod feed;
mod guard;

use super::live::{failed, SocketArg};
use super::CliError;
use axum::extract::{Path as UrlPath, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use feed::Feed;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

const INDEX_HTML: &str = include_str!("assets/index.html");
const VIEWER_JS: &str = include_str!("assets/viewer.js");
const VIEWER_CSS: &str = include_str!("assets/viewer.css");

#[derive(Debug, clap::Args)]
pub struct ViewArgs {
    #[command(flatten)]
    socket: SocketArg,
    /// Address to serve the page on; loopback unless `--listen` names another (anyone who
    /// reaches it can start and stop sweeps). Port 0 picks a free port.
    #[arg(long, default_value = "127.0.0.1:8765")]
    listen: SocketAddr,
    /// A host name the page may also be reached by (e.g. this PC's name when `--listen`
    /// is not loopback); requests naming any other host are refused (DNS rebinding).
    /// Repeatable.
    #[arg(long = "host", value_name = "NAME")]
    hosts: Vec<String>,
}

#[derive(Clone)]
struct App {
    feed: Arc<Mutex<Feed>>,
    socket: PathBuf,
}

impl App {
    /// The latest frame (shared, not copied).
    fn latest(&self) -> Arc<feed::Latest> {
        self.feed
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .latest
            .clone()
    }
}

pub fn view(a: ViewArgs) -> Result<(), CliError> {
    if !a.listen.ip().is_loopback() {
        eprintln!(
            "pptof: serving the viewer on {}: not loopback, so anyone who reaches it can start \
             and stop sweeps",
            a.listen
        );
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| CliError::Failed(format!("cannot start the viewer's runtime: {e}")))?;
    runtime.block_on(serve(a))
}

async fn serve(a: ViewArgs) -> Result<(), CliError> {
    let listener = tokio::net::TcpListener::bind(a.listen)
        .await
        .map_err(|e| CliError::Failed(format!("cannot listen on {}: {e}", a.listen)))?;
    let addr = listener
        .local_addr()
        .map_err(|e| CliError::Failed(format!("the viewer's address: {e}")))?;
    let token =
        guard::new_token().map_err(|e| CliError::Failed(format!("the viewer's token: {e}")))?;
    let guard = guard::Guard::new(addr, &a.hosts, token);
    // The page carries this run's token; its requests that change anything send it back.
    let index: &'static str = Box::leak(
        INDEX_HTML
            .replace("{{token}}", &guard.token)
            .into_boxed_str(),
    );
    let app = App {
        feed: feed::start(a.socket.socket.clone()),
        socket: a.socket.socket.clone(),
    };
    let router = Router::new()
        .route(
            "/",
            get(move || async move { page("text/html; charset=utf-8", index) }),
        )
        .route(
            "/viewer.js",
            get(|| async { page("text/javascript; charset=utf-8", VIEWER_JS) }),
        )
        .route(
            "/viewer.css",
            get(|| async { page("text/css; charset=utf-8", VIEWER_CSS) }),
        )
        .route("/api/state", get(state))
        .route("/api/frame/{output}", get(frame))
        .route("/api/points", get(points))
        .route("/api/start", post(start))
        .route("/api/stop", post(stop))
        .with_state(app)
        .layer(axum::middleware::from_fn_with_state(guard, guarded));
    // The first line on stdout is the page's address (tests and scripts read it).
    println!("http://{addr}/");
    eprintln!(
        "pptof: the viewer of {} is at http://{addr}/ (Ctrl-C stops it)",
        a.socket.socket.display()
    );
    conns::serve(listener, router, async {
        let _ = tokio::signal::ctrl_c().await;
    })
    .await;
    Ok(())
}

/// Every request through the [`guard::Guard`] first; a refusal is its status and words.
async fn guarded(State(guard): State<guard::Guard>, req: Request, next: Next) -> Response {
    match guard.check(req.method(), req.headers()) {
        Ok(()) => next.run(req).await,
        Err((code, message)) => (
            code,
            Json(serde_json::json!({"ok": false, "error": message})),
        )
            .into_response(),
    }
}

fn page(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

/// The live figures, the daemon's status and the latest frame's header.
async fn state(State(app): State<App>) -> Json<serde_json::Value> {
    let f = app.feed.lock().unwrap_or_else(|p| p.into_inner());
    let latest = &f.latest;
    let mut header = serde_json::to_value(&latest.header).unwrap_or_default();
    if let Some(h) = header.as_object_mut() {
        h.remove("arrays");
    }
    let answering = f.answering(std::time::Instant::now());
    Json(serde_json::json!({
        "connected": answering.is_ok(),
        "error": answering.err(),
        "socket": app.socket.display().to_string(),
        "frames": f.frames,
        "fps": f.fps(),
        "seconds_since_frame": f.last_arrival.map(|t| t.elapsed().as_secs_f64()),
        "status": f.status,
        "frame": header,
        "depth_range_m": latest.depth_range_m,
        "points": latest.points.len() / 3,
        "valid": latest.valid,
        "pixels": latest.validity.len(),
    }))
}

async fn frame(State(app): State<App>, UrlPath(output): UrlPath<String>) -> Response {
    let latest = app.latest();
    let Some(h) = &latest.header else {
        return (StatusCode::NOT_FOUND, "no frame yet").into_response();
    };
    let body: Vec<u8> = match output.as_str() {
        "depth" => le_bytes(&latest.depth),
        "amplitude" => le_bytes(&latest.amplitude),
        "crlb" => le_bytes(&latest.crlb),
        "validity" => latest.validity.clone(),
        other => {
            return (
                StatusCode::NOT_FOUND,
                format!("no output `{other}`; allowed: depth, amplitude, crlb, validity"),
            )
                .into_response()
        }
    };
    (
        [
            (header::CONTENT_TYPE, "application/octet-stream".to_string()),
            (
                header::HeaderName::from_static("x-sequence"),
                h.sequence.to_string(),
            ),
            (
                header::HeaderName::from_static("x-width"),
                h.width.to_string(),
            ),
            (
                header::HeaderName::from_static("x-height"),
                h.height.to_string(),
            ),
        ],
        body,
    )
        .into_response()
}

async fn points(State(app): State<App>) -> Response {
    let latest = app.latest();
    (
        [(header::CONTENT_TYPE, "application/octet-stream")],
        le_bytes(&latest.points),
    )
        .into_response()
}

fn le_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[derive(serde::Deserialize)]
struct StartBody {
    sweep: Option<String>,
}

/// Largest body `POST /api/start` reads, bytes (a sweep's name is at most 64 characters).
const MAX_BODY: usize = 4096;

async fn start(State(app): State<App>, req: Request) -> Response {
    let refuse = |code: StatusCode, error: String| {
        (code, Json(serde_json::json!({"ok": false, "error": error}))).into_response()
    };
    let body = match tokio::time::timeout(
        conns::DEADLINE,
        axum::body::to_bytes(req.into_body(), MAX_BODY),
    )
    .await
    {
        Err(_) => {
            return refuse(
                StatusCode::REQUEST_TIMEOUT,
                format!(
                    "the body did not arrive within {} s",
                    conns::DEADLINE.as_secs()
                ),
            )
        }
        Ok(Err(e)) => {
            return refuse(
                StatusCode::PAYLOAD_TOO_LARGE,
                format!("the body: {e} (at most {MAX_BODY} bytes)"),
            )
        }
        Ok(Ok(b)) => b,
    };
    let body: StartBody = if body.iter().all(u8::is_ascii_whitespace) {
        StartBody { sweep: None }
    } else {
        match serde_json::from_slice(&body) {
            Ok(b) => b,
            Err(e) => {
                return refuse(
                    StatusCode::BAD_REQUEST,
                    format!("the body: {e}; allowed: {{\"sweep\": NAME}} or {{}}"),
                )
            }
        }
    };
    command(
        app,
        pptof_protocol::wire::Command::Start { sweep: body.sweep },
    )
    .await
}

async fn stop(State(app): State<App>) -> Response {
    command(app, pptof_protocol::wire::Command::Stop).await
}

/// A command through a connection of its own; the daemon's refusal is passed on as 400
/// with its message, an unreachable daemon as 502.
async fn command(app: App, cmd: pptof_protocol::wire::Command) -> Response {
    let socket = app.socket.clone();
    let r = tokio::task::spawn_blocking(move || {
        let mut c = pptof_client::Client::connect(&socket)?;
        c.request(cmd, Duration::from_secs(5))
    })
    .await;
    match r {
        Ok(Ok(result)) => Json(serde_json::json!({"ok": true, "result": result})).into_response(),
        Ok(Err(e)) => {
            let code = match failed(e) {
                CliError::Input(m) => (StatusCode::BAD_REQUEST, m),
                e => (StatusCode::BAD_GATEWAY, e.to_string()),
            };
            (
                code.0,
                Json(serde_json::json!({"ok": false, "error": code.1})),
            )
                .into_response()
        }
        Err(e) => (
            StatusCode::INTERNAL_SERVER_ERROR,
            Json(serde_json::json!({"ok": false, "error": e.to_string()})),
        )
            .into_response(),
    }
}
