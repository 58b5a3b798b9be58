//! What the client tools write and say: clouds that are the reprojection of their depth
//! through camera_info.yaml, a grab of an idle daemon, a recording cut by a file-size
//! limit.

use super::*;

/// The numbers of `key:`'s `data: [...]` in a camera_info.yaml.
pub fn yaml_matrix(yaml: &str, key: &str) -> Vec<f64> {
    let rest = &yaml[yaml.find(&format!("\n{key}:")).expect(key)..];
    let data = &rest[rest.find("data: [").unwrap() + 7..];
    data[..data.find(']').unwrap()]
        .split(',')
        .map(|v| v.trim().parse().unwrap())
        .collect()
}

/// The points of a binary PLY of x, y, z, intensity (float32) and its header.
pub fn read_ply(path: &Path) -> (String, Vec<[f32; 4]>) {
    let bytes = std::fs::read(path).unwrap();
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    let header = String::from_utf8(bytes[..end].to_vec()).unwrap();
    let points = bytes[end..]
        .chunks_exact(16)
        .map(|c| {
            std::array::from_fn(|k| f32::from_le_bytes(c[4 * k..4 * k + 4].try_into().unwrap()))
        })
        .collect();
    (header, points)
}

/// `grab`'s cloud.ply against the Open3D-style reprojection of depth.npy (the per-pixel
/// median of its `frames` frames over the valid ones) with camera_info.yaml: x = (u - cx)
/// z / fx, y = (v - cy) z / fy, in the camera optical frame.
pub fn cloud_is_the_reprojection_of_the_depth(dir: &Path, frames: usize) {
    let yaml = std::fs::read_to_string(dir.join("camera_info.yaml")).unwrap();
    let k = yaml_matrix(&yaml, "camera_matrix");
    assert_eq!(yaml_matrix(&yaml, "distortion_coefficients"), vec![0.0; 5]);
    assert!(yaml.contains("distortion_model: plumb_bob"), "{yaml}");
    let (fx, cx, fy, cy) = (k[0], k[2], k[4], k[5]);
    let depth = pptof::io::npy::read(&dir.join("depth.npy")).unwrap();
    let amplitude = pptof::io::npy::read(&dir.join("amplitude.npy")).unwrap();
    let validity = pptof::io::npy::read(&dir.join("validity.npy")).unwrap();
    let (h, w) = (depth.shape[1], depth.shape[2]);
    assert!(
        yaml.contains(&format!("image_width: {w}\nimage_height: {h}\n")),
        "{yaml}"
    );
    let mut expected = Vec::new();
    let mut intensity = Vec::new();
    for i in 0..w * h {
        let valid: Vec<usize> = (0..frames)
            .filter(|&f| validity.data[f * w * h + i] == 0.0)
            .collect();
        let mut z: Vec<f64> = valid.iter().map(|&f| depth.data[f * w * h + i]).collect();
        if z.is_empty() {
            continue;
        }
        // The cloud's intensity: the mean amplitude over the frames the median is of.
        intensity.push(
            valid
                .iter()
                .map(|&f| amplitude.data[f * w * h + i])
                .sum::<f64>()
                / valid.len() as f64,
        );
        z.sort_by(f64::total_cmp);
        let m = z.len() / 2;
        let z = if z.len().is_multiple_of(2) {
            0.5 * (z[m - 1] + z[m])
        } else {
            z[m]
        };
        let (u, v) = ((i % w) as f64, (i / w) as f64);
        expected.push([(u - cx) * z / fx, (v - cy) * z / fy, z]);
    }
    let (header, points) = read_ply(&dir.join("cloud.ply"));
    assert!(header.contains("comment frame camera_optical"), "{header}");
    assert_eq!(points.len(), expected.len());
    assert!(points.len() > w * h / 2);
    let worst = points
        .iter()
        .zip(&expected)
        .flat_map(|(p, e)| (0..3).map(move |k| (p[k] as f64 - e[k]).abs()))
        .fold(0.0, f64::max);
    assert!(worst < 1e-6, "cloud and reprojection differ by {worst} m");
    for (p, want) in points.iter().zip(&intensity) {
        assert!(
            p[3].is_finite() && (p[3] as f64 - want).abs() <= 1e-4 * want.abs().max(1.0),
            "intensity {} vs the valid frames' mean amplitude {want}",
            p[3]
        );
    }
}

#[test]
fn grab_against_an_idle_daemon_says_so_and_how_to_start_a_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let mut c = Client::connect(&d.socket).unwrap();
    c.request(Command::Stop, T).unwrap();
    wait_status(&mut c, "idle", |s| {
        s.state == pptof_protocol::status::RunState::Idle
    });
    let t0 = Instant::now();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["grab", "--out"])
        .arg(dir.path().join("g"))
        .arg("--socket")
        .arg(&d.socket)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("pptofd is idle")
            && err.contains("pptof sweep start")
            && err.contains("small-16"),
        "{err}"
    );
    // At once, not after the frame timeout.
    assert!(t0.elapsed() < Duration::from_secs(5));
    d.shutdown().unwrap();
}

#[test]
fn a_recording_cut_by_a_file_size_limit_is_left_partial_and_replays_its_whole_sweeps() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let out = dir.path().join("cut.pptof");
    // 2000 KiB: the setup (about 770 kB: the reference curve, the scene) and four of the
    // small bench's 310 kB sweeps, not ten.
    let o = std::process::Command::new("bash")
        .arg("-c")
        .arg(format!(
            "ulimit -f 2000; exec {} record -n 10 --out {} --socket {}",
            env!("CARGO_BIN_EXE_pptof"),
            out.display(),
            d.socket.display()
        ))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    let partial = dir.path().join("cut.pptof.partial");
    assert!(
        err.contains("File too large") && err.contains(&partial.display().to_string()),
        "{err}"
    );
    assert!(
        !out.exists(),
        "an unfinished recording never takes the finished name"
    );
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .arg("replay")
        .arg(&partial)
        .arg("--out")
        .arg(dir.path().join("replayed"))
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&o.stderr)));
    assert!(v["frames"].as_u64().unwrap() >= 1, "{v}");
    // A finished recording takes its name, and leaves no partial file.
    let whole = dir.path().join("whole.pptof");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["record", "-n", "1", "--out"])
        .arg(&whole)
        .arg("--socket")
        .arg(&d.socket)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(whole.exists() && !dir.path().join("whole.pptof.partial").exists());
    d.shutdown().unwrap();
}

/// The client takes its socket from `$PPTOF_SOCKET` as the Python package does, and a
/// `--truth` scene that cannot be read is refused before a frame is grabbed (nothing is
/// written).
#[test]
fn the_client_honours_pptof_socket_and_checks_its_truth_scene_first() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["status", "--json"])
        .env("PPTOF_SOCKET", &d.socket)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: Status = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s.backend, "sim");
    let out = dir.path().join("grab");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["grab", "-n", "1", "--truth", "/no/such/scene.toml", "--out"])
        .arg(&out)
        .env("PPTOF_SOCKET", &d.socket)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("/no/such/scene.toml"), "{err}");
    assert!(!out.exists(), "nothing grabbed or written");
    d.shutdown().unwrap();
}
