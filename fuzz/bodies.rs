//! The fuzz targets' bodies, shared by the `cargo fuzz` targets (fuzz_targets/, nightly,
//! long runs) and by `tests/it/fuzz_corpora.rs`, which runs each over its seed corpus in
//! fuzz/corpus/ and a seeded number of mutations in every `cargo test`. Each takes any
//! bytes: it may reject them, never panic, and what it asserts must hold for every input.

#![allow(dead_code)] // each cargo fuzz target uses one body

use std::path::Path;

/// A target: its name (its corpus is fuzz/corpus/NAME) and its body.
pub type Target = (&'static str, fn(&[u8]));

/// Every target.
pub const TARGETS: [Target; 8] = [
    ("frame_assembler", frame_assembler),
    ("npy", npy),
    ("psd_reply", psd_reply),
    ("scene", scene),
    ("uvc", uvc),
    ("request", request),
    ("sweeps", sweeps),
    ("recording", recording),
];

/// The board's stream: any bytes, pushed in any split, give frames or counted rejects.
pub fn frame_assembler(data: &[u8]) {
    let split = data.first().copied().unwrap_or(1).max(1) as usize;
    let mut a = pptof::device::pmd::protocol::FrameAssembler::new();
    let mut n = 0;
    for chunk in data.chunks(split) {
        n += a.push(chunk).len() as u64;
    }
    assert_eq!(n, a.stats.frames);
}

/// NPY files: an error, never a panic or a huge allocation.
pub fn npy(data: &[u8]) {
    if let Ok(a) = pptof::io::npy::parse(data, Path::new("fuzz.npy")) {
        assert_eq!(a.shape.iter().product::<usize>(), a.data.len());
    }
}

/// The delayer's replies.
pub fn psd_reply(data: &[u8]) {
    use pptof::device::psd::{parse_reply, Command};
    for cmd in [
        Command::ReadDelay,
        Command::SetDelay(12_340),
        Command::ReadMaxDelay,
    ] {
        let _ = parse_reply(&cmd, data);
    }
}

/// Scene files: parse, or a located error.
pub fn scene(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = hw_sim::scene::SceneConfig::parse(text, Path::new("fuzz.toml"));
    }
}

/// The V4L2 raw-frame decoder.
pub fn uvc(data: &[u8]) {
    let w = 1 + data.first().copied().unwrap_or(0) as usize % 64;
    let rows = 2 + data.get(1).copied().unwrap_or(0) as usize % 8;
    let _ = pptof::device::pmd::uvc::decode(data, w, rows, 0, 0);
}

/// What a client sends the daemon: framing, the JSON header (strict: no repeated keys),
/// the request.
pub fn request(data: &[u8]) {
    use pptof_protocol::wire;
    let mut r = data;
    while let Ok(Some(m)) = wire::read_message(&mut r, 0) {
        let _ = wire::Request::parse(m.header);
    }
}

/// Sweep files (`load_sweep`'s text): sweeps within the delayer's range, or an error
/// naming the line.
pub fn sweeps(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        match pptof::daemon::sweeps::parse(text, Path::new("fuzz.toml"), 50_000) {
            Ok(sweeps) => {
                for s in sweeps {
                    assert!(s.delays.iter().all(|d| d.0 <= 50_000));
                }
            }
            Err(e) => assert!(e.to_string().starts_with("fuzz.toml"), "{e}"),
        }
    }
}

/// Recordings (`pptof replay`'s input): whole sweeps, then at most one error.
pub fn recording(data: &[u8]) {
    // Recordings are read from a file: one per process and thread, removed after.
    let path = std::env::temp_dir().join(format!(
        "pptof-fuzz-{}-{:?}.pptof",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::write(&path, data).unwrap();
    if let Ok(mut rec) = pptof::io::recording::Recording::open(&path) {
        while let Some(r) = rec.next_sweep() {
            match r {
                Ok((_, raw)) => {
                    let n = raw.delays.len() * raw.width * raw.height;
                    assert_eq!((raw.diff.len(), raw.sum.len()), (n, n));
                }
                // A damaged record is passed over; the reading goes on after it.
                Err(e) if e.skippable() => continue,
                Err(_) => break,
            }
        }
    }
    let _ = std::fs::remove_file(&path);
}
