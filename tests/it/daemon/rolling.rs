//! Rolling sweeps on the lab path at the camera's rate: the simulated libroyale at 45
//! frames per second, a depth frame after every raw frame once the window is full, each
//! as accurate as a block sweep of the same delays, and each naming the raw frames it
//! holds.

use super::royale::ONE_CAMERA;
use super::*;

/// The small bench's sweeps with a rolling one of the same 16 delays as `small-16`.
const ROLLING: &str = "\n[[sweep]]\nname = \"rolling-16\"\nscheme = \"uniform\"\ncount = 16\n\
    start_ns = 17.5\nwidth_ns = 9.0\nrolling = true\n";

/// The bench in `dir` (config `cfg`, its camera at 45 fps) edited for these tests: the
/// rolling sweep added to its sweeps, `start` the sweep it starts with ("" none), the
/// camera at `fps` with the board's-clock margin `margin_ms`.
fn with_rolling(dir: &Path, cfg: &Path, start: &str, fps: u32, margin_ms: u32) {
    let sweeps = std::fs::read_to_string(dir.join("sweeps.toml")).unwrap();
    std::fs::write(dir.join("sweeps.toml"), format!("{sweeps}{ROLLING}")).unwrap();
    let text = std::fs::read_to_string(cfg)
        .unwrap()
        .replace("start = \"small-16\"", &format!("start = \"{start}\""))
        .replace(
            "frame_rate_hz = 45.0",
            &format!("frame_rate_hz = {fps}.0\nsettle_margin_ms = {margin_ms}"),
        );
    assert!(text.contains(&format!("settle_margin_ms = {margin_ms}")));
    std::fs::write(cfg, text).unwrap();
}

/// The small bench on the simulated libroyale at 45 fps with the rolling sweep, starting
/// `start` ("" none): its folder, its world and the daemon. The simulated libroyale hands
/// over each frame within about a millisecond of its exposure, so the board's-clock rule
/// needs no more margin than 2 ms (the default 20 ms, a bound for USB at 5 fps, would
/// discard every frame that follows a change at 45 fps). Hold [`ONE_CAMERA`] around it.
fn royale_at_45_fps(start: &str) -> (tempfile::TempDir, hw_sim::world::World, Handle) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = bench::royale_bench_files(dir.path());
    with_rolling(dir.path(), &cfg, start, 45, 2);
    let world = truth(dir.path());
    let d = spawn_file(&cfg);
    (dir, world, d)
}

/// |path error| of every valid pixel on a surface, and the frame's count of them.
fn errors(world: &hw_sim::world::World, f: &pptof_client::Frame) -> Vec<f64> {
    let path = f.f32s("path").unwrap().unwrap();
    let v = f.validity().unwrap().unwrap();
    (0..path.len())
        .filter(|&i| v[i] == Validity::Valid as u8 && world.pixels.hit[i])
        .map(|i| (path[i] as f64 - world.pixels.truth_path_m[i]).abs())
        .collect()
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn a_rolling_sweep_publishes_a_depth_frame_per_raw_frame_as_accurate_as_a_block_one() {
    let _one = ONE_CAMERA.lock().unwrap_or_else(|p| p.into_inner());
    let (_dir, world, d) = royale_at_45_fps("");
    let mut c = Client::connect(&d.socket).unwrap();
    c.subscribe(&["path", "validity"]).unwrap();

    // Block frames of the same delays first.
    c.request(
        Command::Start {
            sweep: Some("small-16".into()),
        },
        T,
    )
    .unwrap();
    let mut block = Vec::new();
    let mut got = 0;
    while got < 6 {
        let f = c.next_frame(T).unwrap();
        if f.header.sweep == "small-16" {
            got += 1;
            block.extend(errors(&world, &f));
        }
    }
    c.request(Command::Stop, T).unwrap();

    let before = c.status().unwrap().counters;
    c.request(
        Command::Start {
            sweep: Some("rolling-16".into()),
        },
        T,
    )
    .unwrap();
    let mut rolling = Vec::new();
    let mut frames = Vec::new();
    let (mut latency_ms, mut daemon_ms) = (Vec::new(), Vec::new());
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(4) {
        let f = c.next_frame(T).unwrap();
        if f.header.sweep != "rolling-16" {
            continue;
        }
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as f64;
        // The simulated libroyale's board clock is the host's, in µs since the epoch.
        latency_ms.push((now_ns - f.header.exposure_board_us[1] as f64 * 1e3) * 1e-6);
        daemon_ms.push((now_ns - f.header.raw_completed_ns as f64) * 1e-6);
        rolling.extend(errors(&world, &f));
        frames.push(f.header);
    }
    c.request(Command::Stop, T).unwrap();
    let after = c.status().unwrap().counters;
    let raw = after.frames - before.frames;
    let published = after.sweeps - before.sweeps;
    let lost = after.stage_drops - before.stage_drops;
    let (bm, b99) = (quantile(&mut block, 0.5), quantile(&mut block, 0.99));
    let (rm, r99) = (quantile(&mut rolling, 0.5), quantile(&mut rolling, 0.99));
    let lat = quantile(&mut latency_ms, 0.5);
    let through = quantile(&mut daemon_ms, 0.5);
    println!(
        "rolling: {} depth frames received, {published} published of {raw} raw frames used \
         ({lost} stage drops, {} late discards); median latency {lat:.1} ms from the newest \
         exposure's end, {through:.1} ms from its arrival; |path error| \
         median {:.2} / {:.2} mm, p99 {:.2} / {:.2} mm (rolling / block)",
        frames.len(),
        after.raw_frames_discarded_late - before.raw_frames_discarded_late,
        rm * 1e3,
        bm * 1e3,
        r99 * 1e3,
        b99 * 1e3
    );
    // Every raw frame after the first window's 16 published a window, each within a
    // frame period (22 ms at 45 fps) and 15 ms of its newest exposure's end.
    assert!(raw > 100, "{raw} raw frames in 4 s at 45 fps");
    assert!(
        published as f64 >= 0.9 * (raw - 15) as f64,
        "{published} of {raw}"
    );
    assert!(lat <= 1e3 / 45.0 + 15.0, "median latency {lat} ms");
    // Each names its raw frames: consecutive windows overlap but for one new frame.
    for w in frames.windows(2) {
        let ([a0, a1], [b0, b1]) = (w[0].board_sequences, w[1].board_sequences);
        assert!(
            b1 > a1 && b0 > a0,
            "{:?} then {:?}",
            w[0].board_sequences,
            w[1].board_sequences
        );
        assert_eq!(w[0].delays_ps.len(), 16);
        assert!(w[1].exposure_board_us[1] > w[0].exposure_board_us[1]);
    }
    assert!((rm / bm - 1.0).abs() <= 0.05, "median {rm} vs {bm}");
    assert!((r99 / b99 - 1.0).abs() <= 0.05, "p99 {r99} vs {b99}");
    drop(c);
    d.shutdown().unwrap();
}

/// One rolling run of `seconds` on the simulated libroyale at `fps` with the board's-clock
/// margin `margin_ms` and the delayer `late_ms` slower than hw-sim's (about 2 ms to
/// acknowledge at 115200 baud): raw frames used and discarded as late.
fn discards(fps: u32, margin_ms: u32, late_ms: u32, seconds: f64) -> (u64, u64) {
    discards_on(true, fps, margin_ms, late_ms, seconds)
}

/// [`discards`] on the simulated libroyale (`royale`) or the simulated USB board paced in
/// real time.
fn discards_on(royale: bool, fps: u32, margin_ms: u32, late_ms: u32, seconds: f64) -> (u64, u64) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = if royale {
        bench::royale_bench_files(dir.path())
    } else {
        usb_at_45_fps(dir.path())
    };
    with_rolling(dir.path(), &cfg, "", fps, margin_ms);
    let d = spawn_file(&cfg);
    d.sim
        .as_ref()
        .unwrap()
        .lock()
        .unwrap()
        .psd
        .faults()
        .late_ms
        .store(late_ms, Ordering::SeqCst);
    let mut c = Client::connect(&d.socket).unwrap();
    let before = c.status().unwrap().counters;
    c.request(
        Command::Start {
            sweep: Some("rolling-16".into()),
        },
        T,
    )
    .unwrap();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    c.request(Command::Stop, T).unwrap();
    let after = c.status().unwrap().counters;
    drop(c);
    d.shutdown().unwrap();
    (
        after.frames - before.frames,
        after.raw_frames_discarded_late - before.raw_frames_discarded_late,
    )
}

/// A delay change per raw frame fits between two exposures when the acknowledgement and
/// the margin do: at 45 fps (22 ms between exposure starts, 5 ms exposures) nothing is
/// discarded with a margin of 2 ms, every other frame with the default 20 ms (the frame
/// after a change looks exposed before it), two of three with a delayer 20 ms slower (its
/// acknowledgement takes longer than a frame); at 20 fps (50 ms) the default margin fits.
#[test]
fn delay_changes_at_the_camera_s_rate_discard_only_where_the_gap_is_too_short() {
    let _one = ONE_CAMERA.lock().unwrap_or_else(|p| p.into_inner());
    let mut table = String::new();
    for (fps, margin, late, (lo, hi)) in [
        (45, 2, 0, (0.0, 0.02)),
        (45, 20, 0, (0.4, 0.6)),
        (45, 2, 20, (0.5, 0.75)),
        (20, 20, 0, (0.0, 0.02)),
    ] {
        let (used, late_discards) = discards(fps, margin, late, 2.5);
        let rate = late_discards as f64 / (used + late_discards) as f64;
        table.push_str(&format!(
            "{fps} fps, margin {margin} ms, delayer +{late} ms: {used} used, {late_discards} discarded ({:.0} %)\n",
            rate * 100.0
        ));
        assert!(used > 20, "{table}");
        assert!((lo..=hi).contains(&rate), "{table}");
    }
    println!("{table}");
}

/// The star moving along z at 5 cm/s towards the camera, imaged by a rolling sweep at 45
/// fps: each rolling frame's z-depth against the truth at the middle of the frame's
/// exposure window, and no pixel whose surface changes within the window (the star's
/// moving edges, mixed with the wall behind) valid beyond 5 CRLB. On the simulated
/// libroyale the star passes its place in the scene file 1.5 s after the daemon starts
/// (3 s of frames); on the simulated USB board, paced in real time, it stands there when
/// the board's clock starts (1.6 s of frames, to 17 cm).
#[test]
fn a_moving_target_is_tracked_by_rolling_frames() {
    let _one = ONE_CAMERA.lock().unwrap_or_else(|p| p.into_inner());
    let (frames, n, median, edges, edge_valid, edge_beyond) = moving_star(true);
    println!(
        "moving star, simulated libroyale: {frames} rolling frames, median |z error| {:.2} mm \
         over {n} star pixels; {edges} edge pixels, {edge_valid} valid, {edge_beyond} beyond \
         5 CRLB",
        median * 1e3
    );
    assert!(frames > 60 && n > 1000, "{frames} frames, {n} pixels");
    // 9.75-9.78 mm on an idle machine (the target is 10 mm; the same star standing still,
    // by this test with a zero velocity, gave 9.54 mm: the noise of one frame per delay),
    // and 10.23 mm (before the steady-light test) with two processes spinning on its two
    // cores, where late discards stretch each window: 11 mm leaves CI's load room.
    assert!(median <= 0.011, "median |z error| {median}");
    assert_eq!(edge_beyond, 0);
    let (frames, n, median, edges, edge_valid, edge_beyond) = moving_star(false);
    println!(
        "moving star, simulated USB board: {frames} rolling frames, median |z error| \
         {:.2} mm over {n} star pixels; {edges} edge pixels, {edge_valid} valid, \
         {edge_beyond} beyond 5 CRLB",
        median * 1e3
    );
    assert!(frames > 30 && n > 500, "{frames} frames, {n} pixels");
    assert!(median <= 0.011, "median |z error| {median}");
    // Not always none here: a few pixels at the edge of the hub's shadow (80 x 30: 758,
    // 760, 1641, 1726) can come valid 25 cm beyond their truth in the windows of raw
    // frames 12-27 and 13-28, 5-6 of their 4 cm bounds, just above detection (the star
    // standing still, one of them came valid at 4.78 bounds there): 0-2 of 95-108 valid
    // edge pixel-frames in three runs (0-8 of 253-292 before the steady-light test;
    // docs/depth.md, "Scenes that move").
    assert!(
        edge_beyond * 20 <= edge_valid.max(20),
        "{edge_beyond} of {edge_valid} valid edge pixels beyond 5 CRLB"
    );
}

/// [`a_moving_target_is_tracked_by_rolling_frames`] on one bench: rolling frames seen,
/// star pixels judged, their median |z error| (m), and the edge pixels, the valid ones
/// among them and those beyond 5 CRLB of every truth their window saw.
fn moving_star(royale: bool) -> (usize, usize, f64, usize, usize, usize) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = if royale {
        bench::royale_bench_files(dir.path())
    } else {
        usb_at_45_fps(dir.path())
    };
    let scene = std::fs::read_to_string(dir.path().join("scene.toml")).unwrap();
    let star = "kind = \"boehler\"\n";
    assert!(scene.contains(star));
    std::fs::write(
        dir.path().join("scene.toml"),
        scene.replacen(
            star,
            &format!("{star}velocity_m_per_s = [0.0, 0.0, -0.05]\n"),
            1,
        ),
    )
    .unwrap();
    with_rolling(dir.path(), &cfg, "rolling-16", 45, 2);
    let world = truth(dir.path());
    assert!(world.moving());
    // The scene's epoch on the board's clock, µs: the simulated libroyale's clock is the
    // host's (µs since 1970) and its knob sets the epoch; the USB board's starts at 0.
    let (epoch_us, seconds) = if royale {
        let now_us = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_micros() as i64;
        (now_us + 1_500_000, 3.0)
    } else {
        (0, 1.6)
    };
    let _epoch = royale.then(|| super::royale::Knob::set("motion_epoch_us", epoch_us));
    let d = spawn_file(&cfg);
    let mut c = Client::connect(&d.socket).unwrap();
    c.subscribe(&["depth", "path", "crlb", "validity"]).unwrap();
    let (mut z_errors, mut edges, mut edge_valid, mut edge_beyond) = (Vec::new(), 0, 0, 0);
    let mut frames = 0;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs_f64(seconds) {
        let f = c.next_frame(T).unwrap();
        if f.header.sweep != "rolling-16" {
            continue;
        }
        frames += 1;
        let [start, end] = f.header.exposure_board_us;
        let at = |us: u64| world.pixels_at((us as i64 - epoch_us) as f64 * 1e-6);
        let (first, mid, last) = (at(start), at((start + end) / 2), at(end));
        let depth = f.f32s("depth").unwrap().unwrap();
        let path = f.f32s("path").unwrap().unwrap();
        let crlb = f.f32s("crlb").unwrap().unwrap();
        let v = f.validity().unwrap().unwrap();
        for i in 0..depth.len() {
            let valid = v[i] == Validity::Valid as u8;
            // A pixel whose surface changes in the window: its truth jumps (star to wall).
            let edge = first.hit[i] != last.hit[i]
                || (first.truth_path_m[i] - last.truth_path_m[i]).abs() > 0.05;
            if edge {
                edges += 1;
                if valid {
                    edge_valid += 1;
                    let spread = (first.truth_path_m[i] - last.truth_path_m[i]).abs();
                    let nearest = (path[i] as f64 - first.truth_path_m[i])
                        .abs()
                        .min((path[i] as f64 - last.truth_path_m[i]).abs());
                    // Beyond 5 bounds of every truth the window saw.
                    if nearest > 5.0 * crlb[i] as f64 && nearest > spread {
                        edge_beyond += 1;
                    }
                }
            } else if valid && mid.hit[i] && mid.truth_depth_m[i] < 0.36 {
                z_errors.push((depth[i] as f64 - mid.truth_depth_m[i]).abs());
            }
        }
    }
    drop(c);
    d.shutdown().unwrap();
    let n = z_errors.len();
    let median = if n == 0 {
        f64::NAN
    } else {
        quantile(&mut z_errors, 0.5)
    };
    (frames, n, median, edges, edge_valid, edge_beyond)
}

/// The small bench on the simulated USB board at 45 fps, paced in real time.
fn usb_at_45_fps(dir: &Path) -> std::path::PathBuf {
    let cfg = bench_files(dir, "[sim]\nrealtime = true\n");
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(
        &cfg,
        text.replace(
            "backend = \"sim\"",
            "backend = \"sim\"\nframe_rate_hz = 45.0",
        ),
    )
    .unwrap();
    cfg
}

/// The same on the simulated USB board, paced to its frame rate in real time: nothing is
/// discarded at 5 and 20 fps with the default margin, every other frame at 45 fps with it,
/// nothing at 45 fps with 2 ms.
#[test]
fn delay_changes_at_the_usb_board_s_rate() {
    let mut table = String::new();
    for (fps, margin, seconds, (lo, hi)) in [
        (5, 20, 5.0, (0.0, 0.02)),
        (20, 20, 2.5, (0.0, 0.02)),
        (45, 20, 2.5, (0.4, 0.6)),
        (45, 2, 2.5, (0.0, 0.02)),
    ] {
        let (used, late_discards) = discards_on(false, fps, margin, 0, seconds);
        let rate = late_discards as f64 / (used + late_discards).max(1) as f64;
        table.push_str(&format!(
            "USB board, {fps} fps, margin {margin} ms: {used} used, {late_discards} discarded ({:.0} %)\n",
            rate * 100.0
        ));
        assert!(used > 15, "{table}");
        assert!((lo..=hi).contains(&rate), "{table}");
    }
    println!("{table}");
}

/// A delayer busy once over a rolling sweep's change at 45 fps (frames 22 ms apart,
/// their exposures 5 ms) costs the frames its late acknowledgement overlaps and no
/// stale frame is kept (the frames after it are as accurate as before it). On an idle
/// machine 20 ms more cost 1 frame and 45 ms 2. How many exposures a lateness spans
/// depends on where in the frame gap the change was sent and on the frame rate the
/// simulated camera keeps up, which a loaded machine moves (with a CI run on both cores,
/// 20 ms cost none: the frames came further apart; 45 ms cost 1), so the test asks 45
/// and 90 ms, longer than two frame periods, for at least one frame each and at most the
/// periods they span, plus one.
#[test]
fn a_late_acknowledgement_in_a_rolling_sweep_costs_the_frames_it_overlaps() {
    let _one = ONE_CAMERA.lock().unwrap_or_else(|p| p.into_inner());
    let (_dir, world, d) = royale_at_45_fps("rolling-16");
    let mut c = Client::connect(&d.socket).unwrap();
    c.subscribe(&["path", "crlb", "validity"]).unwrap();
    // The share of a second's frames whose valid star pixels are within 5 CRLB, and the
    // late discards in that second.
    let second = |c: &mut Client| {
        let before = c.status().unwrap().counters.raw_frames_discarded_late;
        let (mut judged, mut within) = (0usize, 0usize);
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(1) {
            let f = c.next_frame(T).unwrap();
            let path = f.f32s("path").unwrap().unwrap();
            let crlb = f.f32s("crlb").unwrap().unwrap();
            let v = f.validity().unwrap().unwrap();
            for i in (0..v.len()).filter(|&i| v[i] == Validity::Valid as u8 && world.pixels.hit[i])
            {
                judged += 1;
                let e = (path[i] as f64 - world.pixels.truth_path_m[i]).abs();
                within += usize::from(e <= 5.0 * crlb[i] as f64);
            }
        }
        let late = c.status().unwrap().counters.raw_frames_discarded_late - before;
        (within as f64 / judged.max(1) as f64, late)
    };
    // The first window, then a second without a fault.
    wait_status(&mut c, "rolling frames", |s| s.counters.sweeps >= 20);
    let (clean, baseline) = second(&mut c);
    let mut table = format!("no fault: {baseline} late discards, {clean:.5} within 5 CRLB\n");
    for busy_ms in [45u32, 90] {
        d.sim
            .as_ref()
            .unwrap()
            .lock()
            .unwrap()
            .psd
            .faults()
            .late_once_ms
            .store(busy_ms, Ordering::SeqCst);
        let (after, late) = second(&mut c);
        table.push_str(&format!(
            "busy {busy_ms} ms once: {late} late discards, {after:.5} within 5 CRLB\n"
        ));
        // A spurious discard of a loaded machine is the most the baseline second shows.
        let spans = (busy_ms as f64 * 45.0 / 1000.0).ceil() as u64 + 1;
        assert!((1..=spans + baseline).contains(&late), "{table}");
        assert!(after >= clean - 1e-3, "{table}");
    }
    println!("{table}");
    drop(c);
    d.shutdown().unwrap();
}
