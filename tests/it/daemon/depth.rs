//! Depth frames against the scene's ground truth and the CRLB served with them, the depth
//! range of interest, a stage that falls behind.

use super::*;

#[test]
fn depth_frames_match_the_ground_truth_within_three_crlb() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let world = truth(dir.path());
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(&d.socket).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o660, "the socket is group-only");
    let mut c = Client::connect(&d.socket).unwrap();
    c.subscribe(&ALL).unwrap();
    let (mut judged, mut within, mut valid, mut z_ok) = (0, 0, 0, 0);
    let (mut unlit_valid, mut lit, mut lit_valid, mut no_light) = (0, 0, 0, 0);
    for _ in 0..3 {
        let f = c.next_frame(T).unwrap();
        // The bound and detection came from the sensor model and each pixel's A + B.
        assert_eq!(f.header.noise, "model");
        assert_eq!(f.header.sweep, "small-16");
        assert_eq!(f.header.delays_ps.len(), 16);
        assert_eq!((f.header.width, f.header.height), (80, 30));
        // The raw frames' exposure, as the board reported it.
        assert_eq!(f.header.exposure_us, 5000);
        let path = f.f32s("path").unwrap().unwrap();
        let crlb = f.f32s("crlb").unwrap().unwrap();
        let depth = f.f32s("depth").unwrap().unwrap();
        let v = f.validity().unwrap().unwrap();
        for i in 0..path.len() {
            let is_lit = world.pixels.signal_e[i] > 0.0;
            lit += is_lit as usize;
            lit_valid += (is_lit && v[i] == Validity::Valid as u8) as usize;
            unlit_valid += (!is_lit && v[i] == Validity::Valid as u8) as usize;
            no_light += (v[i] == Validity::NoLight as u8) as usize;
            if v[i] != Validity::Valid as u8 {
                assert!(path[i].is_nan() && depth[i].is_nan(), "invalid is NaN");
                continue;
            }
            valid += 1;
            assert!(path[i].is_finite() && crlb[i].is_finite() && crlb[i] > 0.0);
            if !world.pixels.hit[i] {
                continue;
            }
            judged += 1;
            let e = (path[i] as f64 - world.pixels.truth_path_m[i]).abs();
            within += (e <= 3.0 * crlb[i] as f64) as usize;
            let ez = (depth[i] as f64 - world.pixels.truth_depth_m[i]).abs();
            z_ok += (ez <= 3.0 * crlb[i] as f64) as usize;
        }
        // The next frame is read into this one's buffer: it must be judged the same.
        c.recycle(f.payload);
    }
    assert!(valid > 3 * 80 * 30 / 2, "{valid} valid pixels in 3 frames");
    // At a false-alarm rate of 1e-6 per pixel no unlit pixel passes in 7200; the light
    // test takes them.
    assert_eq!(unlit_valid, 0, "unlit pixels marked valid");
    assert!(no_light > 0, "the light test found the shadows");
    assert!(
        lit_valid as f64 >= 0.98 * lit as f64,
        "{lit_valid} of {lit} lit valid"
    );
    let frac = within as f64 / judged as f64;
    // 3 sigma holds for 99.7 % of Gaussian errors; the bound is met, not approached.
    assert!(frac >= 0.97, "{within} of {judged} paths within 3 CRLB");
    // z differs from the path's error by the geometry's factor (about 1/2 here).
    assert!(z_ok as f64 / judged as f64 >= 0.97, "{z_ok} of {judged}");
    d.shutdown().unwrap();
    assert!(!dir.path().join("pptof.sock").exists(), "socket removed");
}

#[test]
fn the_depth_range_of_interest_limits_the_delays_swept() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "\n[depth]\nrange_m = [0.2, 0.3]\n");
    let mut c = Client::connect(&d.socket).unwrap();
    c.request(
        Command::Start {
            sweep: Some("wide".into()),
        },
        T,
    )
    .unwrap();
    let s = wait_status(&mut c, "wide running", |s| {
        s.sweep.as_deref() == Some("wide")
    });
    let n = s.delays_ps.len();
    assert!((4..49).contains(&n), "{n} of 49 delays kept");
    // Only delays that can see a target 0.2..0.3 m away: near the star's ~22 ns peak.
    assert!(
        s.delays_ps.iter().all(|&p| (10_000..36_000).contains(&p)),
        "{:?}",
        s.delays_ps
    );
    c.subscribe(&["path", "validity", "crlb"]).unwrap();
    let world = truth(dir.path());
    let f = loop {
        let f = c.next_frame(T).unwrap();
        if f.header.sweep == "wide" {
            break f;
        }
    };
    assert_eq!(f.header.delays_ps.len(), n);
    let path = f.f32s("path").unwrap().unwrap();
    let crlb = f.f32s("crlb").unwrap().unwrap();
    let v = f.validity().unwrap().unwrap();
    let star: Vec<usize> = (0..v.len())
        .filter(|&i| world.pixels.hit[i] && world.pixels.truth_depth_m[i] < 0.3 && v[i] == 0)
        .collect();
    assert!(star.len() > 100, "{} star pixels valid", star.len());
    let within = star
        .iter()
        .filter(|&&i| (path[i] as f64 - world.pixels.truth_path_m[i]).abs() <= 3.0 * crlb[i] as f64)
        .count();
    assert!(
        within as f64 >= 0.95 * star.len() as f64,
        "{within} of {}",
        star.len()
    );
    d.shutdown().unwrap();
}

#[test]
fn a_depth_stage_that_falls_behind_drops_and_counts_without_blocking_acquisition() {
    // Full-size frames through the slow paper estimator on one thread (about 0.3 s a frame)
    // behind a four-delay sweep that takes about 0.1 s: the stage cannot keep up.
    let dir = tempfile::tempdir().unwrap();
    let cfg = format!(
        "[daemon]\nsocket = \"{}\"\nsocket_group = \"\"\n[camera]\nbackend = \"sim\"\n\
         [scene]\nfile = \"{LIFIMAX}\"\n[sweeps]\nfile = \"sweeps.toml\"\nstart = \"four\"\n\
         [depth]\nestimator = \"paper\"\nthreads = 1\nqueue = 1\n",
        dir.path().join("s.sock").display()
    );
    std::fs::write(
        dir.path().join("sweeps.toml"),
        "[[sweep]]\nname = \"four\"\nscheme = \"uniform\"\ncount = 4\nstart_ns = 18.0\nwidth_ns = 8.0\n",
    )
    .unwrap();
    let path = dir.path().join("slow.toml");
    std::fs::write(&path, cfg).unwrap();
    let d = spawn_file(&path);
    let mut c = Client::connect(&d.socket).unwrap();
    // A subscriber that never reads: the stage estimates for it, and nobody waits on it.
    let mut idle = Client::connect(&d.socket).unwrap();
    idle.subscribe(&["validity"]).unwrap();
    // Drops (a blocking hand-off would never drop), and the stage still delivers.
    wait_status(&mut c, "stage drops and frames", |s| {
        s.counters.stage_drops >= 3 && s.counters.depth_frames >= 1
    });
    c.request(Command::Stop, T).unwrap();
    let s = wait_status(&mut c, "stopped", |s| {
        s.state == pptof_protocol::status::RunState::Idle
    });
    // Once the stage has finished what it holds, every sweep is a frame or a counted drop
    // (a lost sweep would never balance, and the wait would fail).
    let s2 = wait_status(&mut c, "sweeps accounted for", |s| {
        let k = &s.counters;
        k.sweeps == k.depth_frames + k.stage_drops + k.stage_errors + k.sweeps_not_estimated
    });
    assert_eq!(
        s2.counters.sweeps, s.counters.sweeps,
        "no sweep after the stop"
    );
    d.shutdown().unwrap();
}

/// A sweep the depth range of interest leaves with fewer than four delays is refused with
/// the reason when started (from the sweeps file, or loaded through the socket, whose
/// reply names it), and as the config's start sweep the daemon does not start, naming the
/// line; it never says "started" and then faults.
#[test]
fn a_sweep_the_range_leaves_too_few_delays_is_refused_not_started() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = bench_files(dir.path(), "\n[depth]\nrange_m = [0.2, 0.3]\n");
    let narrow = "\n[[sweep]]\nname = \"narrow\"\nscheme = \"explicit\"\n\
                  delays_ns = [0.5, 1.0, 1.5, 40.0, 45.0]\n";
    let mut sweeps = std::fs::read_to_string(dir.path().join("sweeps.toml")).unwrap();
    sweeps.push_str(narrow);
    std::fs::write(dir.path().join("sweeps.toml"), &sweeps).unwrap();
    let d = spawn_file(&cfg);
    let mut c = Client::connect(&d.socket).unwrap();
    wait_status(&mut c, "small-16 running", |s| {
        s.state == pptof_protocol::status::RunState::Running
    });
    let refused = |r: Result<Option<serde_json::Value>, ClientError>| match r {
        Err(ClientError::Refused { kind, message, .. }) => (kind, message),
        other => panic!("not refused: {other:?}"),
    };
    let (kind, message) = refused(c.request(
        Command::Start {
            sweep: Some("narrow".into()),
        },
        T,
    ));
    assert_eq!(kind, "out_of_range");
    assert!(
        message.contains("`narrow`") && message.contains("keeps 0 of its 5 delays"),
        "{message}"
    );
    // Loaded through the socket, the same file gets the verdict it got at start: loaded,
    // with the reply naming the sweep the range refuses, and refused when started.
    let loaded = narrow.replace("\"narrow\"", "\"narrow2\"");
    let reply = c
        .request(
            Command::LoadSweep {
                toml: loaded,
                file: "narrow2.toml".into(),
            },
            T,
        )
        .unwrap()
        .unwrap();
    assert_eq!(reply["loaded"], serde_json::json!(["narrow2"]), "{reply}");
    let why = reply["outside_range"]["narrow2"]
        .as_str()
        .unwrap_or_default();
    assert!(why.contains("keeps 0 of its 5 delays"), "{reply}");
    assert!(
        !why.contains("  "),
        "no runs of spaces in the words: {why:?}"
    );
    let (kind, _) = refused(c.request(
        Command::Start {
            sweep: Some("narrow2".into()),
        },
        T,
    ));
    assert_eq!(kind, "out_of_range");
    let s: Status =
        serde_json::from_value(c.request(Command::Status, T).unwrap().unwrap()).unwrap();
    assert_eq!(s.state, pptof_protocol::status::RunState::Running);
    assert_eq!(
        s.sweep.as_deref(),
        Some("small-16"),
        "the running sweep goes on"
    );
    assert!(s.sweeps.contains(&"narrow2".to_string()), "{:?}", s.sweeps);
    assert!(s.last_fault.is_none(), "{:?}", s.last_fault);
    d.shutdown().unwrap();
    // As the start sweep: no daemon, and the error names the config's line.
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("start = \"small-16\"", "start = \"narrow\"");
    std::fs::write(&cfg, text).unwrap();
    let e = try_spawn_file(&cfg).err().expect("refused");
    let e = e.to_string();
    assert!(
        e.contains("pptofd.toml:") && e.contains("start") && e.contains("keeps 0 of its 5"),
        "{e}"
    );
}

/// A `scheme = "target"` sweep is planned when started, from the last depth frame: the
/// reply and the status carry the plan, the frames of the plan use its raw frames, and the
/// measured p99 |z error| of the star's valid pixels meets the target (within the spread of
/// a few hundred pixels). Without a frame to plan from, the start is refused with the
/// reason, and nothing faults.
#[test]
fn a_target_sweep_is_planned_from_the_last_frame_and_meets_its_target() {
    let target = "\n[[sweep]]\nname = \"precise\"\nscheme = \"target\"\ntarget_mm = 15\n\
                  quantile = \"p99\"\nrange_m = [0.24, 0.28]\nmax_delays = 8\n";
    for with_frames in [false, true] {
        let dir = tempfile::tempdir().unwrap();
        let cfg = bench_files(dir.path(), "");
        let mut sweeps = std::fs::read_to_string(dir.path().join("sweeps.toml")).unwrap();
        sweeps.push_str(target);
        std::fs::write(dir.path().join("sweeps.toml"), &sweeps).unwrap();
        if !with_frames {
            let text = std::fs::read_to_string(&cfg)
                .unwrap()
                .replace("start = \"small-16\"", "start = \"\"");
            std::fs::write(&cfg, text).unwrap();
        }
        let d = spawn_file(&cfg);
        let mut c = Client::connect(&d.socket).unwrap();
        c.subscribe(&["depth", "validity"]).unwrap();
        if with_frames {
            let f = c.next_frame(T).unwrap();
            assert_eq!(f.header.sweep, "small-16");
        }
        let r = c.request(
            Command::Start {
                sweep: Some("precise".into()),
            },
            T,
        );
        if !with_frames {
            match r {
                Err(ClientError::Refused { kind, message, .. }) => {
                    assert_eq!(kind, "cannot_plan");
                    assert!(message.contains("no depth frame yet"), "{message}");
                }
                other => panic!("not refused: {other:?}"),
            }
            assert!(c.status().unwrap().last_fault.is_none());
            d.shutdown().unwrap();
            continue;
        }
        let plan = r.unwrap().unwrap()["plan"].clone();
        let raw = plan["raw_frames"].as_u64().unwrap();
        let m = plan["delays_ns"].as_array().unwrap().len() as u64;
        assert!((4..=8).contains(&m), "{plan}");
        assert_eq!(raw, m * plan["frames_per_delay"].as_u64().unwrap());
        assert!(plan["predicted_p99_m"].as_f64().unwrap() <= 0.015, "{plan}");
        // The status has the plan (and, once its frames come, what they achieve).
        let mut s = c.status().unwrap().plan.expect("the status has the plan");
        s.as_object_mut().unwrap().remove("achieved_m");
        assert_eq!(s, plan);
        let world = truth(dir.path());
        let mut errors = Vec::new();
        let mut frames = 0;
        while frames < 3 {
            let f = c.next_frame(T).unwrap();
            if f.header.sweep != "precise" {
                continue;
            }
            frames += 1;
            assert_eq!(f.header.raw_frames_used, raw);
            // Its frames carry the plan and what they achieve by their own bounds, which
            // is what the plan predicted.
            assert_eq!(f.header.plan.as_ref(), Some(&plan));
            let achieved = f.header.achieved_m.expect("achieved");
            let predicted = plan["predicted_p99_m"].as_f64().unwrap();
            assert!(
                (achieved / predicted - 1.0).abs() < 0.15,
                "{achieved} vs {predicted}"
            );
            assert_eq!(f.header.delays_ps.len() as u64, m);
            let depth = f.f32s("depth").unwrap().unwrap();
            let v = f.validity().unwrap().unwrap();
            for i in 0..v.len() {
                let z = world.pixels.truth_depth_m[i];
                if v[i] == 0 && (0.24..=0.28).contains(&z) {
                    errors.push((depth[i] as f64 - z).abs());
                }
            }
        }
        errors.sort_by(f64::total_cmp);
        assert!(errors.len() > 300, "{} valid star pixels", errors.len());
        let p99 = errors[errors.len() * 99 / 100];
        println!(
            "plan {plan}: measured p99 {:.1} mm over {} pixels",
            p99 * 1e3,
            errors.len()
        );
        assert!(p99 <= 0.015 * 1.15, "p99 {p99}");
        let s = c.status().unwrap().plan.unwrap();
        assert!(s["achieved_m"].as_f64().is_some(), "{s}");
        println!("achieved by the bounds: {} m", s["achieved_m"]);
        // The light drops (a shorter exposure): the frames fall short of the plan, and the
        // daemon plans again from them, with more frames per delay.
        c.request(Command::SetExposure { exposure_us: 2000 }, T)
            .unwrap();
        let k0 = plan["frames_per_delay"].as_u64().unwrap();
        let s = wait_status(&mut c, "planned again", |s| {
            s.counters.replans >= 1
                && s.plan
                    .as_ref()
                    .is_some_and(|p| p["frames_per_delay"].as_u64().unwrap() > k0)
        });
        let again = s.plan.unwrap();
        println!("planned again at 2000 us: {again}");
        assert!(
            again["predicted_p99_m"].as_f64().unwrap() <= 0.015,
            "{again}"
        );
        // Its frames achieve what it predicts.
        let mut again_plain = again.clone();
        again_plain.as_object_mut().unwrap().remove("achieved_m");
        loop {
            let f = c.next_frame(T).unwrap();
            if f.header.plan.as_ref() == Some(&again_plain)
                && f.header.raw_frames_used == again["raw_frames"].as_u64().unwrap()
            {
                let achieved = f.header.achieved_m.unwrap();
                let predicted = again["predicted_p99_m"].as_f64().unwrap();
                assert!(
                    (achieved / predicted - 1.0).abs() < 0.15,
                    "{achieved} vs {predicted}"
                );
                println!("the new plan's frame achieves {achieved} m");
                break;
            }
        }
        // Another sweep's frames carry no plan.
        c.request(
            Command::Start {
                sweep: Some("small-8".into()),
            },
            T,
        )
        .unwrap();
        loop {
            let f = c.next_frame(T).unwrap();
            if f.header.sweep == "small-8" {
                assert!(f.header.plan.is_none() && f.header.achieved_m.is_none());
                break;
            }
        }
        assert!(c.status().unwrap().plan.is_none());
        d.shutdown().unwrap();
    }
}

/// Nothing computed that nobody reads: with no client subscribed to a depth output the
/// stage estimates nothing and counts the sweeps it left; a raw subscriber still gets
/// every sweep; a depth subscriber gets frames again.
#[test]
fn without_a_depth_subscriber_nothing_is_estimated_and_it_is_counted() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let mut c = Client::connect(&d.socket).unwrap();
    let s = wait_status(&mut c, "sweeps left unestimated", |s| {
        s.counters.sweeps >= 3 && s.counters.sweeps_not_estimated >= 3
    });
    assert_eq!(s.counters.depth_frames, 0, "{:?}", s.counters);
    let mut raw = Client::connect(&d.socket).unwrap();
    raw.subscribe(&["raw"]).unwrap();
    // The stage's setup first, then the sweeps.
    let mut m = raw.next_message(Some(T)).unwrap();
    if m.kind == Kind::Setup {
        m = raw.next_message(Some(T)).unwrap();
    }
    assert_eq!(m.kind, Kind::Raw, "a raw subscriber gets the sweep");
    assert_eq!(c.status().unwrap().counters.depth_frames, 0);
    drop(raw);
    c.subscribe(&["validity"]).unwrap();
    let f = c.next_frame(T).unwrap();
    assert_eq!(f.header.sweep, "small-16");
    let k = c.status().unwrap().counters;
    assert!(k.depth_frames >= 1 && k.sweeps_not_estimated >= 3, "{k:?}");
    d.shutdown().unwrap();
}

/// `[depth] mask`: a PNG or NPY of the sensor's size; its zero pixels come as code 9 and the
/// others as before; a mask of another size stops the daemon with the file and the sizes.
#[test]
fn the_pixel_mask_from_the_config_leaves_its_pixels_out() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (80usize, 30usize);
    let needed: Vec<u8> = (0..w * h).map(|i| u8::from(i % w < 40)).collect();
    pptof::io::npy::write_u8(&dir.path().join("mask.npy"), &[h, w], &needed).unwrap();
    let d = spawn(dir.path(), "\n[depth]\nmask = \"mask.npy\"\n");
    let mut c = Client::connect(&d.socket).unwrap();
    c.subscribe(&["validity"]).unwrap();
    let v = c.next_frame(T).unwrap().validity().unwrap().unwrap();
    assert!((0..w * h).all(|i| (v[i] == 9) == (needed[i] == 0)), "{v:?}");
    assert!(v.contains(&0), "the needed half has valid pixels");
    d.shutdown().unwrap();
    let wrong: Vec<u8> = vec![1; 10 * 10];
    pptof::io::npy::write_u8(&dir.path().join("mask.npy"), &[10, 10], &wrong).unwrap();
    let cfg = bench_files(dir.path(), "\n[depth]\nmask = \"mask.npy\"\n");
    let e = try_spawn_file(&cfg).err().expect("refused").to_string();
    assert!(
        e.contains("mask.npy") && e.contains("10 x 10") && e.contains("80 x 30"),
        "{e}"
    );
}

/// A sweep whose first depth frame leaves almost no pixel valid is said at once: four
/// delays at 40-49 ns, past the correlation peak of the bench's surfaces, give a status
/// note naming the sweep, its valid count, its commonest reasons and what to change; the
/// next sweep, whose first frame is mostly valid, clears it.
#[test]
fn a_sweep_that_cannot_reach_depth_here_is_said_by_its_first_frame() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let mut c = Client::connect(&d.socket).unwrap();
    c.request(
        Command::LoadSweep {
            toml: "[[sweep]]\nname = \"late\"\nscheme = \"uniform\"\ncount = 4\nstart_ns = 40.0\nwidth_ns = 9.0\n".into(),
            file: "late.toml".into(),
        },
        T,
    )
    .unwrap();
    c.subscribe(&["validity"]).unwrap();
    let frame_of = |c: &mut Client, name: &str| loop {
        let f = c.next_frame(T).unwrap();
        if f.header.sweep == name {
            return f;
        }
    };
    c.request(
        Command::Start {
            sweep: Some("late".into()),
        },
        T,
    )
    .unwrap();
    let f = frame_of(&mut c, "late");
    let v = f.validity().unwrap().unwrap();
    let valid = v.iter().filter(|&&x| x == Validity::Valid as u8).count();
    assert!(valid * 100 < v.len(), "{valid} of {} valid", v.len());
    let s = wait_status(&mut c, "the first frame judged", |s| s.sweep_note.is_some());
    let note = s.sweep_note.unwrap();
    println!("{note}");
    assert!(
        note.starts_with(&format!(
            "sweep `late`: its first depth frame has {valid} of {} pixels valid (",
            v.len()
        )),
        "{note}"
    );
    c.request(
        Command::Start {
            sweep: Some("small-16".into()),
        },
        T,
    )
    .unwrap();
    frame_of(&mut c, "small-16");
    let s = wait_status(&mut c, "the note cleared", |s| s.sweep_note.is_none());
    assert_eq!(s.sweep.as_deref(), Some("small-16"));
    drop(c);
    d.shutdown().unwrap();
}

/// `[depth] multipath = "bound"`: every frame's header counts the valid pixels the bound
/// met and resolved (docs/depth.md, "Multipath"); without it the header has none. On this
/// bench's 9 ns sweep (16 delays 0.6 ns apart inside one lobe) the returns' spread is
/// barely measurable, so the widened bounds exceed a guess uniform over the window and
/// nearly every pixel becomes "no signal" (measured: 3 valid in two frames of 2,400
/// pixels, 3,626 without it): the bound says the sweep cannot exclude multipath, instead
/// of promising what it cannot keep.
#[test]
fn the_multipath_bound_is_counted_on_every_frame() {
    let valid_of = |c: &mut Client, bound: bool| {
        let mut total = 0;
        for _ in 0..2 {
            let f = c.next_frame(T).unwrap();
            let v = f.validity().unwrap().unwrap();
            let valid = v.iter().filter(|&&x| x == Validity::Valid as u8).count() as u64;
            let mixed = v.iter().filter(|&&x| x == Validity::Mixed as u8).count() as u64;
            match (bound, f.header.multipath) {
                (true, Some(m)) => {
                    let met = m.bounded + m.resolved;
                    assert!(met >= valid && met <= valid + mixed, "{m:?} {valid}");
                }
                (false, None) => {}
                (_, other) => panic!("bound {bound}: {other:?}"),
            }
            total += valid;
            c.recycle(f.payload);
        }
        total
    };
    let mut valid = Vec::new();
    for (bound, extra) in [(false, ""), (true, "\n[depth]\nmultipath = \"bound\"\n")] {
        let dir = tempfile::tempdir().unwrap();
        let d = spawn(dir.path(), extra);
        let mut c = Client::connect(&d.socket).unwrap();
        c.subscribe(&["validity", "crlb"]).unwrap();
        valid.push(valid_of(&mut c, bound));
        drop(c);
        d.shutdown().unwrap();
    }
    println!("valid pixels in two frames without and with the multipath bound: {valid:?}");
    assert!(valid[0] > 3000 && valid[1] * 20 < valid[0], "{valid:?}");
}
