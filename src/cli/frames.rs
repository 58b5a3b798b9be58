//! `pptof grab`, `pptof record` and `pptof replay`: depth frames from the daemon (or from a
//! recording run through the same depth stage) into files.
//!
//! A frame set in `--out`: `depth.npy` (float32 N x H x W, z in metres, NaN invalid),
//! `path.npy` (float32 N x H x W, total path c tau, metres), `amplitude.npy`, `crlb.npy`
//! (float32 N x H x W, metres), `validity.npy` (uint8 N x H x W, docs/depth.md's codes),
//! and from the per-pixel median over the N frames `depth.png` (16-bit, millimetres,
//! 0 = invalid) and `cloud.ply`. The median of a pixel is over its valid frames only (a
//! pixel valid in none is left out), and the cloud's `intensity` is the mean amplitude
//! over the same frames. With `--truth SCENE` the depth is compared with the scene's
//! ground truth and the errors printed in the JSON line.

use super::cloud::{write_cloud, FrameArg};
use super::live::{failed, SocketArg};
use super::{ensure_dir, CliError};
use crate::depth::placement::Placement;
use crate::depth::Validity;
use crate::io::npy;
use crate::io::ply::CloudFrame;
use crate::stage::{DepthOutput, Stage, Worker};
use crate::study::progress::Progress;
use pptof_client::Frame;
use pptof_protocol::setup::Setup;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Frames collected for writing.
#[derive(Default)]
struct FrameSet {
    width: usize,
    height: usize,
    depth: Vec<f32>,
    path: Vec<f32>,
    amplitude: Vec<f32>,
    crlb: Vec<f32>,
    validity: Vec<u8>,
    frames: usize,
    sequences: Vec<u64>,
}

impl FrameSet {
    /// Each frame's count of every validity code, by name.
    fn validity_counts(&self) -> serde_json::Value {
        let n = (self.width * self.height).max(1);
        self.validity
            .chunks(n)
            .map(|f| serde_json::Value::Object(Validity::counts(f)))
            .collect()
    }

    fn push(&mut self, w: usize, h: usize, seq: u64, o: Outputs) -> Result<(), CliError> {
        if self.frames > 0 && (w, h) != (self.width, self.height) {
            return Err(CliError::Failed(format!(
                "frame {seq} is {w}x{h}, the earlier ones {}x{}",
                self.width, self.height
            )));
        }
        let n = w * h;
        let check = |name: &str, len: usize| {
            if len == n {
                Ok(())
            } else {
                Err(CliError::Failed(format!(
                    "frame {seq}: `{name}` has {len} values for {w}x{h}"
                )))
            }
        };
        check("depth", o.depth.len())?;
        check("path", o.path.len())?;
        check("amplitude", o.amplitude.len())?;
        check("crlb", o.crlb.len())?;
        check("validity", o.validity.len())?;
        self.width = w;
        self.height = h;
        self.depth.extend(o.depth);
        self.path.extend(o.path);
        self.amplitude.extend(o.amplitude);
        self.crlb.extend(o.crlb);
        self.validity.extend(o.validity);
        self.frames += 1;
        self.sequences.push(seq);
        Ok(())
    }

    /// Per-pixel median over the frames of the valid depths (NaN where none is valid; of
    /// an even count, the mean of the two middle values).
    fn median_depth(&self) -> Vec<f64> {
        let n = self.width * self.height;
        let mut v = Vec::with_capacity(self.frames);
        (0..n)
            .map(|i| {
                v.clear();
                v.extend(
                    (0..self.frames)
                        .map(|k| k * n + i)
                        .filter(|&j| self.validity[j] == Validity::Valid as u8)
                        .map(|j| self.depth[j] as f64)
                        .filter(|z| z.is_finite()),
                );
                if v.is_empty() {
                    return f64::NAN;
                }
                v.sort_by(f64::total_cmp);
                let m = v.len() / 2;
                if v.len().is_multiple_of(2) {
                    0.5 * (v[m - 1] + v[m])
                } else {
                    v[m]
                }
            })
            .collect()
    }

    fn write(
        &self,
        out: &Path,
        placement: Option<&Placement>,
        frame: CloudFrame,
    ) -> Result<(), CliError> {
        ensure_dir(out)?;
        let shape = [self.frames, self.height, self.width];
        let f = |name: &str| out.join(name);
        npy::write_f32(&f("depth.npy"), &shape, &self.depth)?;
        npy::write_f32(&f("path.npy"), &shape, &self.path)?;
        npy::write_f32(&f("amplitude.npy"), &shape, &self.amplitude)?;
        npy::write_f32(&f("crlb.npy"), &shape, &self.crlb)?;
        npy::write_u8(&f("validity.npy"), &shape, &self.validity)?;
        let median = self.median_depth();
        let io = |e: std::io::Error, name: &str| {
            CliError::Failed(format!("cannot write {}: {e}", f(name).display()))
        };
        crate::io::depth_png::write_depth_png(&f("depth.png"), self.width, self.height, &median)
            .map_err(|e| io(e, "depth.png"))?;
        if let Some(p) = placement {
            let n = self.width * self.height;
            let points = median
                .iter()
                .enumerate()
                .filter(|(_, z)| z.is_finite())
                .map(|(i, &z)| {
                    // Over the frames the median's depths came from: the valid ones.
                    let valid: Vec<f32> = (0..self.frames)
                        .filter(|&k| self.validity[k * n + i] == Validity::Valid as u8)
                        .map(|k| self.amplitude[k * n + i])
                        .collect();
                    (i, z, valid.iter().sum::<f32>() / valid.len().max(1) as f32)
                });
            write_cloud(out, p, frame, points)?;
        }
        Ok(())
    }

    /// Errors against a scene's ground truth, as JSON fields.
    fn compare(
        &self,
        truth: &Path,
        cfg: hw_sim::scene::SceneConfig,
    ) -> Result<serde_json::Value, CliError> {
        let world = hw_sim::world::World::new(cfg)?;
        let px = &world.pixels;
        if (px.width, px.height) != (self.width, self.height) {
            return Err(CliError::Input(format!(
                "{}: the camera is {}x{}, the frames {}x{}",
                truth.display(),
                px.width,
                px.height,
                self.width,
                self.height
            )));
        }
        let n = self.width * self.height;
        let lit: Vec<bool> = px.signal_e.iter().map(|&e| e > 0.0).collect();
        let mut acc = crate::depth::accuracy::Accuracy::default();
        let wide = |v: &[f32]| -> Vec<f64> { v.iter().map(|&x| x as f64).collect() };
        for k in 0..self.frames {
            let frame = k * n..(k + 1) * n;
            let (path, crlb) = (
                wide(&self.path[frame.clone()]),
                wide(&self.crlb[frame.clone()]),
            );
            let depth = (!self.depth.is_empty()).then(|| wide(&self.depth[frame.clone()]));
            acc.add(
                crate::depth::accuracy::Outputs {
                    validity: &self.validity[frame],
                    path_m: &path,
                    crlb_m: &crlb,
                    depth_m: depth.as_deref(),
                },
                crate::depth::accuracy::Truth {
                    path_m: &px.truth_path_m,
                    depth_m: &px.truth_depth_m,
                    hit: &px.hit,
                    lit: &lit,
                    mixed: (!px.mixed.is_empty()).then_some(&px.mixed[..]),
                },
            );
        }
        let mut json = acc.to_json();
        json["truth"] = serde_json::json!(truth.display().to_string());
        Ok(json)
    }
}

/// One frame's outputs, owned.
struct Outputs {
    depth: Vec<f32>,
    path: Vec<f32>,
    amplitude: Vec<f32>,
    crlb: Vec<f32>,
    validity: Vec<u8>,
}

fn from_frame(f: &Frame) -> Result<Outputs, CliError> {
    let bad =
        |e: pptof_protocol::wire::WireError| CliError::Failed(format!("a frame from pptofd: {e}"));
    let get = |name: &str| -> Result<Vec<f32>, CliError> {
        f.f32s(name)
            .map_err(bad)?
            .ok_or_else(|| CliError::Failed(format!("the frame has no `{name}`")))
    };
    Ok(Outputs {
        depth: get("depth")?,
        path: get("path")?,
        amplitude: get("amplitude")?,
        crlb: get("crlb")?,
        validity: f
            .validity()
            .map_err(bad)?
            .ok_or_else(|| CliError::Failed("the frame has no `validity`".into()))?,
    })
}

/// The daemon's placement: its scene, with the camera's own lens where it has one.
fn placement_of(setup: &Setup) -> Result<Option<Placement>, CliError> {
    crate::stage::setup::placement(setup)
        .map_err(|e| CliError::Failed(format!("the daemon's scene: {e}")))
}

/// An error saying what to do when the daemon runs no sweep (so no frame will come).
fn refuse_idle(c: &mut pptof_client::Client) -> Result<(), CliError> {
    let s = c.status().map_err(failed)?;
    if s.state != pptof_protocol::status::RunState::Idle {
        return Ok(());
    }
    Err(CliError::Failed(format!(
        "pptofd is idle: no sweep is running, so no frame will come. Start one with `pptof \
         sweep start NAME` (loaded: {}), then grab again",
        s.sweeps.join(", ")
    )))
}

/// Why no depth frame came within `t`, from the daemon's state: a bench at fault or a dead
/// thread says so with the daemon's own words, a running sweep may just be long.
fn no_frame_why(c: &mut pptof_client::Client, t: Duration) -> String {
    use pptof_protocol::status::RunState;
    let within = format!("no depth frame from pptofd within {:.1} s", t.as_secs_f64());
    let Ok(s) = c.status() else {
        return format!("{within}, and it did not answer `status` either");
    };
    let fault = s.last_fault.as_ref().filter(|f| !f.recovered);
    match (s.state, fault) {
        (RunState::Faulted, f) => format!(
            "{within}: it cannot make frames until restarted ({}); `journalctl -u pptofd` \
             has the details",
            f.map_or("a thread ended".into(), |f| f.message.clone())
        ),
        (_, Some(f)) => format!(
            "{within}: its bench is at fault and it is trying to recover ({}: {}); \
             `pptof status` and `pptof doctor` tell more",
            f.kind, f.message
        ),
        _ => format!(
            "{within} (its sweep is running: a long sweep needs a longer --timeout; \
             `pptof status` shows its progress)"
        ),
    }
}

/// `-n` within 1..=`max` and `--timeout` within (0, 86400] s.
fn check_count_and_timeout(count: usize, max: usize, timeout: f64) -> Result<(), CliError> {
    if !(1..=max).contains(&count) {
        return Err(CliError::Input(format!("-n {count}: allowed: 1 to {max}")));
    }
    if !(timeout > 0.0 && timeout <= 86_400.0) {
        return Err(CliError::Input(format!(
            "--timeout {timeout}: allowed: (0, 86400] s"
        )));
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct GrabArgs {
    #[command(flatten)]
    socket: SocketArg,
    /// Depth frames to grab.
    #[arg(short = 'n', long, default_value_t = 1)]
    count: usize,
    /// Output directory (created if needed).
    #[arg(long)]
    out: PathBuf,
    /// Compare with this scene's ground truth (simulated bench).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Give up when no frame arrives for this long, s.
    #[arg(long, default_value_t = 30.0)]
    timeout: f64,
    #[command(flatten)]
    frame: FrameArg,
}

/// The `--truth` scene, read before any frame is taken: a scene that cannot be read is
/// refused before the work, not after it.
fn truth_scene(path: Option<&Path>) -> Result<Option<hw_sim::scene::SceneConfig>, CliError> {
    Ok(path.map(hw_sim::scene::SceneConfig::load).transpose()?)
}

pub fn grab(a: GrabArgs) -> Result<(), CliError> {
    check_count_and_timeout(a.count, 10_000, a.timeout)?;
    let truth = truth_scene(a.truth.as_deref())?;
    let mut c = a.socket.connect()?;
    let setup = c.setup().map_err(failed)?;
    let placement = placement_of(&setup)?;
    if placement.is_none() {
        return Err(CliError::Failed(
            "the daemon has no bench geometry ([scene] file), so no z-depth".into(),
        ));
    }
    refuse_idle(&mut c)?;
    c.subscribe(&["depth", "path", "amplitude", "validity", "crlb"])
        .map_err(failed)?;
    let mut set = FrameSet::default();
    let t0 = Instant::now();
    let mut latency = Vec::new();
    let (mut bench, mut used, mut discarded) = (Vec::new(), Vec::new(), Vec::new());
    let mut last_drops = Default::default();
    let mut sweep = String::new();
    while set.frames < a.count {
        let f = match c.next_frame(Duration::from_secs_f64(a.timeout)) {
            Ok(f) => f,
            Err(pptof_client::ClientError::Timeout(t)) => {
                refuse_idle(&mut c)?;
                return Err(CliError::Failed(no_frame_why(&mut c, t)));
            }
            Err(e) => return Err(failed(e)),
        };
        eprintln!(
            "pptof: frame {} ({}/{}): sweep {}, {} delays, {} raw frames ({} discarded), {:.2} bench s, latency {:.1} ms",
            f.header.sequence,
            set.frames + 1,
            a.count,
            f.header.sweep,
            f.header.delays_ps.len(),
            f.header.raw_frames_used,
            f.header.raw_frames_discarded,
            f.header.bench_seconds,
            f.header.latency_ms
        );
        latency.push(f.header.latency_ms);
        bench.push(f.header.bench_seconds);
        used.push(f.header.raw_frames_used);
        discarded.push(f.header.raw_frames_discarded);
        last_drops = f.header.drops;
        sweep.clone_from(&f.header.sweep);
        let o = from_frame(&f)?;
        set.push(f.header.width, f.header.height, f.header.sequence, o)?;
        c.recycle(f.payload);
    }
    let seconds = t0.elapsed().as_secs_f64();
    set.write(&a.out, placement.as_ref(), a.frame.frame)?;
    let mut line = serde_json::json!({
        "frames": set.frames,
        "sequences": set.sequences,
        "sweep": sweep,
        "seconds": seconds,
        "latency_ms": latency,
        "bench_seconds": bench,
        "raw_frames_used": used,
        "raw_frames_discarded": discarded,
        "drops": last_drops,
        "client_dropped": c.dropped,
        "validity": set.validity_counts(),
        "out": a.out.display().to_string(),
    });
    if let (Some(t), Some(cfg)) = (&a.truth, truth) {
        line["error"] = set.compare(t, cfg)?;
    }
    println!("{line}");
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    #[command(flatten)]
    socket: SocketArg,
    /// Raw sweeps to record.
    #[arg(short = 'n', long, default_value_t = 1)]
    count: usize,
    /// The recording (created or replaced); with --npy, a folder.
    #[arg(long)]
    out: PathBuf,
    /// Write each sweep as NPY files in OUT/0000, OUT/0001, ... (sweep.npy, intensity.npy,
    /// delays.npy, saturated.npy, black_level.toml), the files `pptof depth --in` and
    /// `pptof calibrate --in` and `calibrate noise` read, instead of a recording.
    #[arg(long)]
    npy: bool,
    /// Give up when no sweep arrives for this long, s.
    #[arg(long, default_value_t = 60.0)]
    timeout: f64,
}

pub fn record(a: RecordArgs) -> Result<(), CliError> {
    check_count_and_timeout(a.count, 100_000, a.timeout)?;
    let mut c = a.socket.connect()?;
    let setup = c.setup().map_err(failed)?;
    if a.npy {
        // Each raw sweep into its own folder of NPY files.
        let dark = setup.noise.map(|n| n.dark_offset_dn);
        each_raw(&mut c, &a, |m, n| {
            let (_, raw) = crate::io::recording::raw_sweep(m).map_err(|e| {
                CliError::Failed(format!("the daemon's raw sweep is malformed: {e}"))
            })?;
            let dir = a.out.join(format!("{n:04}"));
            super::record_npy::write_sweep(&dir, &raw, dark, &setup.reference)
        })?;
        println!(
            "{}",
            serde_json::json!({"sweeps": a.count, "client_dropped": c.dropped, "out": a.out.display().to_string(), "format": "npy"})
        );
        return Ok(());
    }
    let rec_err = |e: crate::io::recording::RecordError| CliError::Failed(e.to_string());
    let mut rec = crate::io::recording::Recorder::create(&a.out, &setup).map_err(rec_err)?;
    each_raw(&mut c, &a, |m, _| rec.write(m).map_err(rec_err))?;
    let n = rec.finish().map_err(rec_err)?;
    println!(
        "{}",
        serde_json::json!({"sweeps": n, "client_dropped": c.dropped, "out": a.out.display().to_string()})
    );
    Ok(())
}

/// Subscribe to raw sweeps and hand `a.count` of them to `keep` (with their index from 0),
/// with progress on stderr and the daemon's events said there too.
fn each_raw(
    c: &mut pptof_client::Client,
    a: &RecordArgs,
    mut keep: impl FnMut(&pptof_protocol::wire::Message, usize) -> Result<(), CliError>,
) -> Result<(), CliError> {
    c.subscribe(&["raw"]).map_err(failed)?;
    let timeout = Duration::from_secs_f64(a.timeout);
    let mut progress = Progress::new("record", a.count);
    let mut n = 0;
    while n < a.count {
        let m = c.next_message(Some(timeout)).map_err(failed)?;
        match m.kind {
            pptof_protocol::wire::Kind::Raw => {
                keep(&m, n)?;
                n += 1;
                progress.tick();
                if !progress.drawn() {
                    eprintln!("pptof: recorded sweep {n}/{}", a.count);
                }
                c.recycle(m.payload);
            }
            pptof_protocol::wire::Kind::Event => eprintln!("pptof: {}", m.header),
            _ => {}
        }
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// A recording from `pptof record`.
    file: PathBuf,
    /// Output directory (created if needed).
    #[arg(long)]
    out: PathBuf,
    /// Compare with this scene's ground truth.
    #[arg(long)]
    truth: Option<PathBuf>,
    #[command(flatten)]
    frame: FrameArg,
}

pub fn replay(a: ReplayArgs) -> Result<(), CliError> {
    let truth = truth_scene(a.truth.as_deref())?;
    let rec_err = |e: crate::io::recording::RecordError| CliError::Input(e.to_string());
    let mut rec = crate::io::recording::Recording::open(&a.file).map_err(rec_err)?;
    let placement = placement_of(&rec.setup)?;
    let stage = std::sync::Arc::new(
        Stage::new(rec.setup.clone())
            .map_err(|e| CliError::Input(format!("{}: {e}", a.file.display())))?,
    );
    let mut worker = Worker::new(stage);
    let mut out = DepthOutput::default();
    let mut set = FrameSet::default();
    let t0 = Instant::now();
    let mut estimate_s = 0.0;
    // A recording cut short (a killed recorder, a full disk) keeps its whole sweeps: they
    // are replayed and written, and the damage is reported after them. A record whose
    // checksum, delays or arrays are wrong is named and skipped, never replayed.
    let mut damaged = None;
    let mut skipped: Vec<String> = Vec::new();
    if !rec.checked {
        eprintln!(
            "pptof: {} was recorded before recordings carried checksums: damage to it cannot \
             be detected",
            a.file.display()
        );
    }
    let mut progress = Progress::counter("replay");
    while let Some(r) = rec.next_sweep() {
        let raw = match r {
            Ok((_, raw)) => raw,
            Err(e) if e.skippable() => {
                eprintln!("pptof: {e}");
                skipped.push(e.to_string());
                continue;
            }
            Err(e) => {
                damaged = Some(e.to_string());
                break;
            }
        };
        worker
            .process(&raw, placement.is_some(), &mut out)
            .map_err(|e| CliError::Input(format!("{}: {e}", a.file.display())))?;
        estimate_s += out.estimate_ms * 1e-3;
        let n = out.width * out.height;
        let o = Outputs {
            depth: if out.depth.is_empty() {
                vec![f32::NAN; n]
            } else {
                out.depth.clone()
            },
            path: out.path.clone(),
            amplitude: out.amplitude.clone(),
            crlb: out.crlb.clone(),
            validity: out.validity.clone(),
        };
        set.push(out.width, out.height, set.frames as u64, o)?;
        progress.tick();
        if !progress.drawn() {
            eprintln!("pptof: replayed sweep {}", set.frames);
        }
    }
    if set.frames == 0 {
        return Err(CliError::Input(match (damaged, skipped.first()) {
            (Some(e), _) => format!("no whole sweep before the damage: {e}"),
            (None, Some(e)) => format!("no whole sweep: every one is damaged, the first: {e}"),
            (None, None) => format!("{}: no sweeps recorded", a.file.display()),
        }));
    }
    set.write(&a.out, placement.as_ref(), a.frame.frame)?;
    let mut line = serde_json::json!({
        "frames": set.frames,
        "seconds": t0.elapsed().as_secs_f64(),
        "seconds_in_estimator": estimate_s,
        "validity": set.validity_counts(),
        "out": a.out.display().to_string(),
    });
    if let (Some(t), Some(cfg)) = (&a.truth, truth) {
        line["error"] = set.compare(t, cfg)?;
    }
    line["checksums"] = serde_json::json!(rec.checked);
    if let Some(e) = &damaged {
        line["damaged_tail"] = serde_json::json!(e);
    }
    if !skipped.is_empty() {
        line["damaged_records"] = serde_json::json!(skipped);
    }
    println!("{line}");
    match (damaged, skipped.len()) {
        (Some(e), _) => Err(CliError::Failed(format!(
            "{} whole sweeps replayed into {}; the rest of the recording is damaged: {e}",
            set.frames,
            a.out.display()
        ))),
        (None, n) if n > 0 => Err(CliError::Failed(format!(
            "{} whole sweeps replayed into {}; {n} damaged records skipped (named above)",
            set.frames,
            a.out.display()
        ))),
        _ => Ok(()),
    }
}
