//! pptofd on the simulated bench at full size (640x240, the LiFiMAX Boehler scene, M = 16):
//! the latency from a sweep's last raw frame to its depth frame read by a client, with the
//! depth error of those frames against the scene's ground truth printed beside it, three
//! times: a client subscribed to every output (2.6 MB a frame) with sweeps back to back,
//! where the simulator renders the next sweep on the same two cores while the depth stage
//! works, and with sweeps a second apart, where the depth stage has the cores as on a real
//! bench (there the acquisition thread waits on USB transfers and uses little CPU); and a
//! client subscribed to the z-depth and validity only (0.77 MB), back to back. Then the
//! delayer's command overhead per delay at 115200 baud (set + acknowledged read-back
//! through the simulated unit on a pseudo-terminal, which models the byte time).
//!
//! After each latency run the depth stage alone is timed on one of that run's raw sweeps,
//! sweep after sweep: this virtual machine's speed moves by up to 2x from hour to hour,
//! and that line tells a slow host from a slow daemon.

use criterion::{criterion_group, criterion_main, Criterion};
use pptof::daemon::config::Config;
use pptof::daemon::notify::Notifier;
use pptof::daemon::{Handle, Options};
use pptof::depth::Validity;
use pptof::device::delay::DelayPs;
use pptof_client::Client;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

fn daemon(dir: &std::path::Path, min_period_ms: u64) -> Handle {
    let root = env!("CARGO_MANIFEST_DIR");
    let cfg = format!(
        "[daemon]\nsocket = \"{}\"\nsocket_group = \"\"\n[camera]\nbackend = \"sim\"\n\
         [scene]\nfile = \"{root}/config/scenes/lifimax-25cm.toml\"\n\
         [sweeps]\nfile = \"{root}/config/sweeps/paper.toml\"\nstart = \"lifimax-m16\"\n\
         min_period_ms = {min_period_ms}\n",
        dir.join("bench.sock").display()
    );
    let path = dir.join("bench.toml");
    std::fs::write(&path, cfg).unwrap();
    Handle::spawn(Options {
        config: Config::load(&path).unwrap(),
        socket: None,
        notifier: Notifier::none(),
        signals: false,
    })
    .unwrap()
}

/// Every output a client can subscribe to (17 bytes a pixel, 2.6 MB a frame).
const EVERY: &[&str] = &["depth", "path", "amplitude", "validity", "crlb"];
/// What a client placing points needs: z-depth and validity (5 bytes a pixel).
const DEPTH: &[&str] = &["depth", "validity"];

fn latency(c: &mut Criterion) {
    latency_with(c, "back to back", 0, EVERY);
    latency_with(c, "sweeps 1 s apart", 1000, EVERY);
    latency_with(c, "back to back, depth + validity", 0, DEPTH);
}

fn latency_with(c: &mut Criterion, pacing: &str, min_period_ms: u64, outputs: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let d = daemon(dir.path(), min_period_ms);
    let mut client = Client::connect(&d.socket).unwrap();
    client.subscribe(outputs).unwrap();
    // The error these frames are served at, against the scene's ground truth.
    let scene = hw_sim::scene::SceneConfig::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/scenes/lifimax-25cm.toml"
    )))
    .unwrap();
    let world = hw_sim::world::World::new(scene).unwrap();
    let f = client.next_frame(Duration::from_secs(30)).unwrap();
    let z = f.f32s("depth").unwrap().unwrap();
    let v = f.validity().unwrap().unwrap();
    let mut err: Vec<f64> = (0..z.len())
        .filter(|&i| v[i] == Validity::Valid as u8 && world.pixels.hit[i])
        .map(|i| (z[i] as f64 - world.pixels.truth_depth_m[i]).abs())
        .collect();
    err.sort_by(f64::total_cmp);
    eprintln!(
        "daemon frames: {} x {}, M = {}, {:.0} % valid, median |z error| {:.1} mm, p95 {:.1} mm",
        f.header.width,
        f.header.height,
        f.header.delays_ps.len(),
        100.0 * v.iter().filter(|&&x| x == 0).count() as f64 / v.len() as f64,
        1e3 * err[err.len() / 2],
        1e3 * err[err.len() * 95 / 100]
    );
    let mut g = c.benchmark_group("daemon");
    g.sample_size(10);
    // Every frame's latency, for the median (criterion reports the mean, which one frame
    // delayed by this machine's host can move by milliseconds).
    let mut each = Vec::new();
    g.bench_function(
        format!("last raw frame to client, 640x240 M=16, {pacing}"),
        |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    let f = client.next_frame(Duration::from_secs(30)).unwrap();
                    let got = now_ns();
                    let latency =
                        Duration::from_nanos(got.saturating_sub(f.header.raw_completed_ns));
                    each.push(latency.as_secs_f64() * 1e3);
                    total += latency;
                    client.recycle(f.payload);
                }
                total
            })
        },
    );
    g.finish();
    if each.is_empty() {
        // Filtered out on the command line: nothing was timed.
        drop(client);
        d.shutdown().unwrap();
        return;
    }
    each.sort_by(f64::total_cmp);
    eprintln!(
        "daemon latency ({pacing}): {} frames, median {:.2} ms, p10 {:.2} ms, p90 {:.2} ms",
        each.len(),
        each[each.len() / 2],
        each[each.len() / 10],
        each[each.len() * 9 / 10]
    );
    let s = client.status().unwrap();
    eprintln!(
        "daemon status ({pacing}): estimate median {:?} ms, delivery median {:?} ms, sweep median {:?} ms, drops board {} stage {} client {}",
        s.latency.estimate.median_ms,
        s.latency.delivery.median_ms,
        s.latency.sweep.median_ms,
        s.counters.board_drops,
        s.counters.stage_drops,
        s.counters.client_drops
    );
    drop(client);
    let (setup, raw) = one_raw_sweep(&d.socket);
    d.shutdown().unwrap();
    host_speed(pacing, setup, &raw, outputs.contains(&"depth"));
}

/// The daemon's depth-stage setup and one raw sweep, as a recording client gets them.
fn one_raw_sweep(
    socket: &std::path::Path,
) -> (pptof_protocol::setup::Setup, pptof::acquisition::RawSweep) {
    let mut c = Client::connect(socket).unwrap();
    let setup = c.setup().unwrap();
    c.subscribe(&["raw"]).unwrap();
    loop {
        let m = c.next_message(Some(Duration::from_secs(30))).unwrap();
        if m.kind == pptof_protocol::wire::Kind::Raw {
            return (setup, pptof::io::recording::raw_sweep(&m).unwrap().1);
        }
    }
}

/// The depth stage alone on `raw`, sweep after sweep with the daemon stopped: how fast the
/// host runs the estimator at this moment, for reading the latency beside it (this
/// machine's speed moves by up to 2x from hour to hour).
fn host_speed(
    pacing: &str,
    setup: pptof_protocol::setup::Setup,
    raw: &pptof::acquisition::RawSweep,
    depth: bool,
) {
    let stage = std::sync::Arc::new(pptof::stage::Stage::new(setup).unwrap());
    let mut worker = pptof::stage::Worker::new(stage);
    let mut out = pptof::stage::DepthOutput::default();
    worker.process(raw, depth, &mut out).unwrap();
    let mut ms: Vec<f64> = (0..21)
        .map(|_| {
            worker.process(raw, depth, &mut out).unwrap();
            out.estimate_ms
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    eprintln!(
        "depth stage alone ({pacing}), sweep after sweep: median {:.2} ms, p10 {:.2} ms, p90 {:.2} ms over {}",
        ms[ms.len() / 2],
        ms[ms.len() / 10],
        ms[ms.len() * 9 / 10],
        ms.len()
    );
}

fn delayer(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let sim = hw_sim::instruments::psd::PsdSim::spawn(&dir.path().join("psd"), 115_200).unwrap();
    let mut psd = pptof::device::psd::Psd::open(sim.path(), 115_200).unwrap();
    let mut k = 0u32;
    let mut g = c.benchmark_group("delayer");
    g.sample_size(20);
    g.bench_function("set + acknowledge one delay at 115200 baud", |b| {
        b.iter(|| {
            k = (k + 1) % 4000;
            psd.set_delay(DelayPs(10 * k)).unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, latency, delayer);
criterion_main!(benches);
