//! The fuzz targets (fuzz/bodies.rs) as a stable test, so every `cargo test` and CI runs
//! them: each over its seed corpus in fuzz/corpus/TARGET and a fixed, seeded number of
//! mutations of each seed (bit flips, random bytes, cuts, insertions, repeats, splices with
//! another seed). An input that panics is saved to target/fuzz-failures/ and named in the
//! failure, to replay with `cargo +nightly fuzz run TARGET FILE`. Long runs stay with
//! `cargo fuzz` (fuzz/Cargo.toml).
//!
//! `PPTOF_WRITE_CORPORA=1 cargo test --release --test fuzz_corpora` writes the seeds anew
//! from the code that makes them (below); they are committed.

#[path = "../../fuzz/bodies.rs"]
mod bodies;

use pptof_base::rng::Rng;
use std::path::{Path, PathBuf};

const CORPUS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/corpus");
/// Mutations run per seed.
const MUTATIONS: usize = 2000;

/// One mutation of `seed` (with `other`, another seed of the target, for splices).
fn mutate(rng: &mut Rng, seed: &[u8], other: &[u8]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = |rng: &mut Rng, v: &Vec<u8>| rng.below(v.len() as u64 + 1) as usize;
        match rng.below(7) {
            0 if !v.is_empty() => {
                let i = at(rng, &v).min(v.len() - 1);
                v[i] ^= 1 << rng.below(8);
            }
            1 if !v.is_empty() => {
                let i = at(rng, &v).min(v.len() - 1);
                v[i] = rng.below(256) as u8;
            }
            2 => {
                let i = at(rng, &v);
                v.truncate(i);
            }
            3 => {
                let i = at(rng, &v);
                let n = rng.below(16) as usize;
                let bytes: Vec<u8> = (0..n).map(|_| rng.below(256) as u8).collect();
                v.splice(i..i, bytes);
            }
            4 if !v.is_empty() => {
                let i = at(rng, &v).min(v.len() - 1);
                let n = (rng.below(64) as usize).min(v.len() - i);
                let part = v[i..i + n].to_vec();
                let j = at(rng, &v);
                v.splice(j..j, part);
            }
            5 => {
                let i = at(rng, &v);
                let j = rng.below(other.len() as u64 + 1) as usize;
                v.truncate(i);
                v.extend_from_slice(&other[j..]);
            }
            _ if !v.is_empty() => {
                // An interesting number where a length or a count may sit.
                let i = at(rng, &v).min(v.len().saturating_sub(4));
                let n: u32 = [0, 1, 0x7f, 0xff, 0xffff, u32::MAX, 1 << 31][rng.below(7) as usize];
                for (k, b) in n.to_le_bytes().iter().enumerate() {
                    if let Some(x) = v.get_mut(i + k) {
                        *x = *b;
                    }
                }
            }
            _ => v.push(rng.below(256) as u8),
        }
    }
    v
}

/// Run `body` on `input`; a panic saves the input and fails with its path.
fn run(target: &str, body: fn(&[u8]), input: &[u8]) {
    if std::panic::catch_unwind(|| body(input)).is_err() {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("../fuzz-failures");
        std::fs::create_dir_all(&dir).unwrap();
        let h = input.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
            (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
        });
        let path = dir.join(format!("{target}-{h:016x}"));
        std::fs::write(&path, input).unwrap();
        panic!(
            "fuzz target `{target}` panicked on {} ({} bytes)",
            path.display(),
            input.len()
        );
    }
}

fn seeds(target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = Path::new(CORPUS).join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
        .into_iter()
        .map(|p| {
            let b = std::fs::read(&p).unwrap();
            (p, b)
        })
        .collect()
}

#[test]
fn every_fuzz_target_survives_its_corpus_and_its_mutations() {
    if std::env::var_os("PPTOF_WRITE_CORPORA").is_some() {
        write_corpora();
    }
    let mut runs = 0;
    for (k, (target, body)) in bodies::TARGETS.iter().enumerate() {
        let seeds = seeds(target);
        assert!(!seeds.is_empty(), "no seeds for `{target}`");
        let mut rng = Rng::new(0x5eed + k as u64);
        for (i, (_, seed)) in seeds.iter().enumerate() {
            let other = &seeds[(i + 1) % seeds.len()].1;
            run(target, *body, seed);
            for _ in 0..MUTATIONS {
                run(target, *body, &mutate(&mut rng, seed, other));
                runs += 1;
            }
        }
    }
    eprintln!("{runs} mutated inputs");
    assert!(runs >= bodies::TARGETS.len() * MUTATIONS);
}

/// Each seed is accepted by its target's parser as it stands (a corpus of rejects would
/// teach the fuzzer nothing past the first check).
#[test]
fn the_seeds_are_inputs_their_parsers_accept() {
    use pptof_protocol::wire;
    for (p, b) in seeds("npy") {
        pptof::io::npy::parse(&b, &p).unwrap();
    }
    for (p, b) in seeds("frame_assembler") {
        let mut a = pptof::device::pmd::protocol::FrameAssembler::new();
        assert!(!a.push(&b).is_empty(), "{}", p.display());
    }
    for (p, b) in seeds("request") {
        let m = wire::read_message(&mut &b[..], 0).unwrap().unwrap();
        wire::Request::parse(m.header).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
    for (p, b) in seeds("sweeps") {
        pptof::daemon::sweeps::parse(std::str::from_utf8(&b).unwrap(), &p, 50_000).unwrap();
    }
    for (p, b) in seeds("scene") {
        hw_sim::scene::SceneConfig::parse(std::str::from_utf8(&b).unwrap(), &p).unwrap();
    }
    for (p, _) in seeds("recording") {
        let mut rec = pptof::io::recording::Recording::open(&p).unwrap();
        assert!(rec.next_sweep().unwrap().is_ok());
    }
}

/// The seeds, from the code that writes each format.
fn write_corpora() {
    use pptof_protocol::wire::{self, ArrayInfo, Kind, Message};
    let root = Path::new(CORPUS);
    let put = |target: &str, name: &str, bytes: &[u8]| {
        let dir = root.join(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(name), bytes).unwrap();
    };
    let tmp = tempfile::tempdir().unwrap();
    // NPY: the three dtypes the tools write.
    let f = tmp.path().join("a.npy");
    pptof::io::npy::write_f64(&f, &[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
    put("npy", "f64-2x3", &std::fs::read(&f).unwrap());
    pptof::io::npy::write_f32(&f, &[4], &[0.5, -1.0, f32::NAN, 3.0]).unwrap();
    put("npy", "f32-4", &std::fs::read(&f).unwrap());
    pptof::io::npy::write_u8(&f, &[2, 2], &[0, 1, 2, 9]).unwrap();
    put("npy", "u8-2x2", &std::fs::read(&f).unwrap());
    // The board's frames.
    let frame = |sequence| pptof::device::pmd::protocol::RawFrame {
        sequence,
        timestamp_us: 1000 * sequence as u64,
        flags: 0,
        width: 4,
        height: 2,
        exposure_us: 5000,
        tap_a: (0..8).map(|i| 100 + i).collect(),
        tap_b: (0..8).map(|i| 4000 - i).collect(),
        metadata: vec![7; 4],
    };
    let one = pptof::device::pmd::protocol::encode(&frame(1));
    put("frame_assembler", "one-frame", &one);
    let mut two = one.clone();
    two.extend(pptof::device::pmd::protocol::encode(&frame(2)));
    put("frame_assembler", "two-frames", &two);
    // The delayer's replies.
    for (name, text) in [
        ("ok", "OK\r\n"),
        ("delay", "12340\r\n"),
        ("err", "ERR3\r\n"),
        ("echo", "SD12340\r\nOK\r\n"),
    ] {
        put("psd_reply", name, text.as_bytes());
    }
    // Scenes and sweeps as shipped.
    for s in ["boehler-25cm", "lifimax-25cm"] {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/scenes/{s}.toml"));
        put("scene", s, &std::fs::read(p).unwrap());
    }
    let paper = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sweeps/paper.toml");
    put("sweeps", "paper", &std::fs::read(paper).unwrap());
    put(
        "sweeps",
        "target",
        b"[[sweep]]\nname = \"t\"\nscheme = \"target\"\ntarget_mm = 20\nquantile = \"p99\"\nrange_m = [0.2, 0.3]\n\n[[sweep]]\nname = \"e\"\nscheme = \"explicit\"\ndelays_ns = [17.5, 18.0, 19.25, 20.0]\nframes_per_delay = 3\n",
    );
    // The V4L2 buffer: 8 columns, 2 rows of 16-bit words.
    put("uvc", "8x2", &(0..64u8).collect::<Vec<u8>>());
    put("uvc", "zeros", &[0u8; 96]);
    // Client requests.
    for (name, header) in [
        ("status", serde_json::json!({"id": 1, "cmd": "status"})),
        (
            "subscribe",
            serde_json::json!({"id": 2, "cmd": "subscribe", "outputs": ["depth", "validity"]}),
        ),
        (
            "start",
            serde_json::json!({"id": 3, "cmd": "start", "sweep": "lifimax-m16"}),
        ),
        (
            "load",
            serde_json::json!({"id": 4, "cmd": "load_sweep", "file": "s.toml",
            "toml": "[[sweep]]\nname = \"six\"\nscheme = \"uniform\"\ncount = 6\nstart_ns = 18.0\nwidth_ns = 8.0\n"}),
        ),
        (
            "exposure",
            serde_json::json!({"id": 5, "cmd": "set_exposure", "exposure_us": 4000}),
        ),
    ] {
        put("request", name, &wire::encode(Kind::Request, &header, &[]));
    }
    // A recording: a setup and one raw sweep of 4 delays over 3 x 2 pixels.
    let setup = pptof_protocol::setup::Setup {
        estimator: pptof_protocol::setup::StageEstimator::Ml,
        zero_offset: false,
        reference: (0..64)
            .map(|k| {
                let t = (k as f64 - 32.0) * 1e-10;
                [t, (-(t / 1e-9).powi(2)).exp()]
            })
            .collect(),
        scene_toml: None,
        depth_offset_m: 0.0,
        threads: 1,
        noise: None,
        false_alarm: 1e-6,
        modulation_false_alarm: 1e-6,
        mixed_false_alarm: None,
        steady_light_false_alarm: None,
        ambiguity_false_alarm: None,
        multipath_rate: None,
        surfaces_m: None,
        mask_runs: None,
        camera_info: None,
        lens: None,
    };
    let (m, n) = (4, 6);
    let diff: Vec<u8> = (0..m * n).flat_map(|i| (i as f32).to_le_bytes()).collect();
    let sum: Vec<u8> = (0..m * n)
        .flat_map(|i| (100.0 + i as f32).to_le_bytes())
        .collect();
    let mut payload = diff.clone();
    payload.extend(&sum);
    payload.extend([0u8; 6]);
    let array = |name: &str, dtype: &str, shape: Vec<usize>, offset, bytes| ArrayInfo {
        name: name.into(),
        dtype: dtype.into(),
        shape,
        offset,
        bytes,
    };
    let header = wire::RawHeader {
        sweep: "s".into(),
        timestamp_ns: 1,
        delays_ps: vec![17_500, 18_000, 18_500, 19_000],
        sequences: vec![vec![1], vec![2], vec![3], vec![4]],
        width: 3,
        height: 2,
        frames_dropped: 0,
        bench_seconds: 0.8,
        raw_frames_used: 4,
        raw_frames_discarded_settle: 0,
        raw_frames_discarded_late: 0,
        threshold: None,
        arrays: vec![
            array("diff", "<f4", vec![m, 2, 3], 0, diff.len()),
            array("sum", "<f4", vec![m, 2, 3], diff.len(), sum.len()),
            array("saturated", "|u1", vec![2, 3], 2 * diff.len(), 6),
        ],
    };
    let path = tmp.path().join("r.pptof");
    let mut rec = pptof::io::recording::Recorder::create(&path, &setup).unwrap();
    rec.write(&Message {
        kind: Kind::Raw,
        header: serde_json::to_value(&header).unwrap(),
        payload,
    })
    .unwrap();
    rec.finish().unwrap();
    put("recording", "one-sweep", &std::fs::read(&path).unwrap());
}
