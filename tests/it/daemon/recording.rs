//! Recordings of the daemon's raw sweeps: replayed, they give the frames the daemon
//! served; cut anywhere, their whole sweeps replay; damaged or forged records are named and
//! skipped; recorded as NPY folders, they feed the offline tools.

use super::*;

#[test]
fn a_recording_replays_to_the_frames_the_daemon_served() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let mut c = Client::connect(&d.socket).unwrap();
    let setup = c.setup().unwrap();
    c.subscribe(&["path", "validity", "raw"]).unwrap();
    let mut raws = Vec::new();
    let mut served = Vec::new();
    let t0 = Instant::now();
    while served.len() < 2 || raws.len() < 3 {
        let m = c.next_message(Some(T)).unwrap();
        match m.kind {
            Kind::Setup => assert_eq!(
                m.header_as::<pptof_protocol::setup::Setup>().unwrap(),
                setup
            ),
            Kind::Raw => raws.push(m),
            Kind::Depth => served.push(m),
            _ => {}
        }
        assert!(t0.elapsed() < 2 * T);
    }
    let file = dir.path().join("session.pptof");
    let mut rec = pptof::io::recording::Recorder::create(&file, &setup).unwrap();
    for m in &raws {
        rec.write(m).unwrap();
    }
    assert_eq!(rec.finish().unwrap(), raws.len());
    let mut replay = pptof::io::recording::Recording::open(&file).unwrap();
    let stage = std::sync::Arc::new(pptof::stage::Stage::new(replay.setup.clone()).unwrap());
    let mut worker = pptof::stage::Worker::new(stage);
    let mut matched = 0;
    while let Some(r) = replay.next_sweep() {
        let (_, raw) = r.unwrap();
        let mut out = pptof::stage::DepthOutput::default();
        worker.process(&raw, false, &mut out).unwrap();
        let seqs = [
            raw.sequences[0][0],
            *raw.sequences.last().unwrap().last().unwrap(),
        ];
        for m in &served {
            let h: wire::FrameHeader = m.header_as().unwrap();
            if h.board_sequences == seqs {
                let f = pptof_client::Frame {
                    header: h,
                    payload: m.payload.clone(),
                };
                let path = f.f32s("path").unwrap().unwrap();
                assert_eq!(path.len(), out.path.len());
                for (a, b) in path.iter().zip(&out.path) {
                    assert!(a == b || (a.is_nan() && b.is_nan()), "{a} vs {b}");
                }
                assert_eq!(f.validity().unwrap().unwrap(), out.validity);
                matched += 1;
            }
        }
    }
    assert!(matched >= 1, "a served frame matched its replayed sweep");
    d.shutdown().unwrap();

    // Cut anywhere, the recording replays every whole sweep before the cut: at a sweep's
    // end cleanly, inside one with the whole ones written and exit status 1 naming the
    // damage, inside the first with exit status 2 and nothing written.
    let whole = std::fs::read(&file).unwrap();
    let mut ends = Vec::new();
    for k in 0..=raws.len() {
        let part = dir.path().join(format!("part{k}.pptof"));
        let mut rec = pptof::io::recording::Recorder::create(&part, &setup).unwrap();
        for m in &raws[..k] {
            rec.write(m).unwrap();
        }
        rec.finish().unwrap();
        ends.push(std::fs::metadata(&part).unwrap().len() as usize);
    }
    let pptof = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
            .args(args)
            .output()
            .unwrap()
    };
    for k in 0..raws.len() {
        for cut in [
            ends[k + 1],
            ends[k] + 1,
            (ends[k] + ends[k + 1]) / 2,
            ends[k + 1] - 1,
        ] {
            let cut_file = dir.path().join("cut.pptof");
            std::fs::write(&cut_file, &whole[..cut]).unwrap();
            let out = dir.path().join(format!("cut-{cut}"));
            let o = pptof(&[
                "replay",
                cut_file.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ]);
            let whole_sweeps = if cut == ends[k + 1] { k + 1 } else { k };
            let err = String::from_utf8_lossy(&o.stderr);
            if whole_sweeps == 0 {
                assert_eq!(o.status.code(), Some(2), "cut at {cut}: {err}");
                assert!(err.contains("no whole sweep"), "{err}");
                continue;
            }
            let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
            assert_eq!(v["frames"], whole_sweeps, "cut at {cut}");
            let path = pptof::io::npy::read(&out.join("path.npy")).unwrap();
            assert_eq!(path.shape[0], whole_sweeps);
            if cut == ends[k + 1] {
                assert!(o.status.success(), "cut at {cut}: {err}");
            } else {
                assert_eq!(o.status.code(), Some(1), "cut at {cut}: {err}");
                assert!(
                    err.contains("damaged") && v["damaged_tail"].is_string(),
                    "{err}"
                );
            }
        }
    }
}

/// A recording proves itself whole record by record: one flipped byte in a sweep's payload,
/// a sweep whose delays are all the same and one whose arrays overlap (each forged with a
/// valid checksum) are each named by record index and byte offset and skipped; the other
/// sweeps replay and the exit status is 1.
#[test]
fn a_damaged_or_forged_record_is_named_and_skipped_never_replayed() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let mut c = Client::connect(&d.socket).unwrap();
    let setup = c.setup().unwrap();
    c.subscribe(&["raw"]).unwrap();
    let mut raws = Vec::new();
    while raws.len() < 3 {
        let m = c.next_message(Some(T)).unwrap();
        if m.kind == Kind::Raw {
            raws.push(m);
        }
    }
    d.shutdown().unwrap();
    let write = |name: &str, msgs: &[wire::Message]| {
        let file = dir.path().join(name);
        let mut rec = pptof::io::recording::Recorder::create(&file, &setup).unwrap();
        for m in msgs {
            rec.write(m).unwrap();
        }
        rec.finish().unwrap();
        file
    };
    let replay = |file: &std::path::Path| {
        let out = dir.path().join(format!(
            "{}-out",
            file.file_name().unwrap().to_string_lossy()
        ));
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
            .args([
                "replay",
                file.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ])
            .output()
            .unwrap();
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_default();
        (
            o.status.code(),
            v,
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    // Where record 2 (the second sweep) starts: the magic, the setup record and the first
    // sweep's record before it.
    let whole = write("whole.pptof", &raws);
    let bytes = std::fs::read(&whole).unwrap();
    let one = write("one.pptof", &raws[..1]);
    let second_at = std::fs::metadata(&one).unwrap().len() as usize;
    let two = write("two.pptof", &raws[..2]);
    let third_at = std::fs::metadata(&two).unwrap().len() as usize;
    let (code, v, err) = replay(&whole);
    assert_eq!((code, v["frames"].as_u64()), (Some(0), Some(3)), "{err}");
    assert_eq!(v["checksums"], true);

    let mut flipped = bytes.clone();
    flipped[(second_at + third_at) / 2] ^= 0x10;
    let file = dir.path().join("flipped.pptof");
    std::fs::write(&file, &flipped).unwrap();
    let (code, v, err) = replay(&file);
    assert_eq!(code, Some(1), "{err}");
    assert_eq!(v["frames"], 2, "the two whole sweeps replay: {v}");
    let named = format!("record 2 at byte {second_at}: checksum");
    assert!(err.contains(&named), "{named:?} in {err}");
    assert_eq!(
        v["damaged_records"].as_array().map(Vec::len),
        Some(1),
        "{v}"
    );

    let forge = |edit: &dyn Fn(&mut serde_json::Value)| {
        let mut m = raws[1].clone();
        edit(&mut m.header);
        vec![raws[0].clone(), m, raws[2].clone()]
    };
    let same = forge(&|h| {
        let first = h["delays_ps"][0].clone();
        for d in h["delays_ps"].as_array_mut().unwrap() {
            *d = first.clone();
        }
    });
    let overlapping = forge(&|h| {
        let at = h["arrays"][0]["offset"].clone();
        h["arrays"][1]["offset"] = at;
    });
    for (name, msgs, words) in [
        ("same-delays.pptof", same, "twice; allowed: distinct delays"),
        ("overlapping.pptof", overlapping, "overlap"),
    ] {
        let file = write(name, &msgs);
        let (code, v, err) = replay(&file);
        assert_eq!(code, Some(1), "{name}: {err}");
        assert_eq!(v["frames"], 2, "{name}: {v}");
        assert!(
            err.contains(&format!("record 2 at byte {second_at}")) && err.contains(words),
            "{name}: {err}"
        );
    }
}

/// `pptof record --npy`: each raw sweep as the NPY folder the offline tools read. Its
/// delays are the sweep's, its A + B keeps the black level `black_level.toml` states, and
/// `pptof depth --in` of it (which reads that black level) places the star at the ground
/// truth's depth.
#[test]
fn a_sweep_recorded_as_npy_feeds_the_offline_tools() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let world = truth(dir.path());
    let out = dir.path().join("npy");
    let socket = d.socket.clone();
    let run = |args: &[&str]| {
        serde_json::from_slice::<serde_json::Value>(&pptof_at(&socket, args)).unwrap()
    };
    let line = run(&["record", "--npy", "-n", "2", "--out", out.to_str().unwrap()]);
    assert_eq!(
        (line["sweeps"].as_u64(), line["format"].as_str()),
        (Some(2), Some("npy"))
    );
    d.shutdown().unwrap();
    let first = out.join("0000");
    for f in [
        "sweep.npy",
        "intensity.npy",
        "delays.npy",
        "saturated.npy",
        "reference.npy",
    ] {
        assert!(first.join(f).is_file(), "{f}");
    }
    assert!(out.join("0001/sweep.npy").is_file());
    let delays = pptof::io::npy::read(&first.join("delays.npy")).unwrap();
    assert_eq!(delays.shape, vec![16]);
    assert!((delays.data[0] - 17.5e-9).abs() < 1e-15 && (delays.data[15] - 26.5e-9).abs() < 1e-15);
    let black = std::fs::read_to_string(first.join("black_level.toml")).unwrap();
    assert!(black.contains("dark_offset_dn = 128.0"), "{black}");
    let sum = pptof::io::npy::read(&first.join("intensity.npy")).unwrap();
    assert_eq!(sum.shape, vec![16, 30, 80]);
    // The pixels the lamp does not reach read the black level (and the room's ambient
    // light): their mean over every plane, whose read noise (7 DN a sample) averages out
    // (one sample alone lies below the black level about half the time).
    let unlit: Vec<usize> = (0..80 * 30)
        .filter(|&i| world.pixels.signal_e[i] == 0.0)
        .collect();
    assert!(unlit.len() > 100, "{} unlit pixels", unlit.len());
    let dark: Vec<f64> = (0..16)
        .flat_map(|k| unlit.iter().map(move |&i| k * 80 * 30 + i))
        .map(|j| sum.data[j])
        .collect();
    let mean = dark.iter().sum::<f64>() / dark.len() as f64;
    assert!((127.0..200.0).contains(&mean), "{mean} over {}", dark.len());
    let depth_dir = dir.path().join("depth");
    let scene = dir.path().join("scene.toml");
    run(&[
        "depth",
        "--in",
        first.to_str().unwrap(),
        "--geometry",
        scene.to_str().unwrap(),
        "--surfaces-m",
        "0.1,1.0",
        "--out",
        depth_dir.to_str().unwrap(),
    ]);
    let z = pptof::io::npy::read(&depth_dir.join("depth.npy")).unwrap();
    let mut errors: Vec<f64> = (0..80 * 30)
        .filter(|&i| z.data[i].is_finite() && world.pixels.hit[i])
        .map(|i| (z.data[i] - world.pixels.truth_depth_m[i]).abs())
        .collect();
    assert!(errors.len() > 80 * 30 / 2, "{} valid", errors.len());
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    println!(
        "record --npy, then pptof depth: {} valid, median |z error| {:.1} mm",
        errors.len(),
        median * 1e3
    );
    assert!(median < 0.03, "median |z error| {median} m");
}
