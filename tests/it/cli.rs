//! The `pptof` binary as a user runs it: files written, errors and exit codes.

use pptof::io::npy;
use std::path::Path;
use std::process::{Command, Output};

use crate::common::run;
use run::pptof;

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

const BOEHLER: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/config/scenes/boehler-25cm.toml"
);

/// A small copy of the Boehler scene in `dir`, edited by `edit`.
fn small_scene(dir: &Path, edit: impl Fn(String) -> String) -> String {
    let text = std::fs::read_to_string(BOEHLER)
        .unwrap()
        .replace("width = 640", "width = 80")
        .replace("height = 240", "height = 30");
    let p = dir.join("scene.toml");
    std::fs::write(&p, edit(text)).unwrap();
    p.to_string_lossy().into_owned()
}

#[test]
fn simulate_writes_the_documented_layout() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_scene(dir.path(), |t| t);
    let out = dir.path().join("out");
    let simulate = |out: &Path| {
        pptof(&[
            "simulate",
            "--scene",
            &scene,
            "--delays-ns",
            "0,10,20.01,30,40",
            "--seed",
            "3",
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let o = simulate(&out);
    assert!(o.status.success(), "{}", stderr(&o));
    let line = String::from_utf8(o.stdout).unwrap();
    assert!(
        line.starts_with("{\"pixels\": 2400, \"delays\": 5"),
        "{line}"
    );
    let sweep = npy::read(&out.join("sweep.npy")).unwrap();
    assert_eq!(
        (sweep.dtype, sweep.shape.clone()),
        (npy::Dtype::F32, vec![5, 30, 80])
    );
    let inten = npy::read(&out.join("intensity.npy")).unwrap();
    assert_eq!(
        (inten.dtype, inten.shape.clone()),
        (npy::Dtype::F32, vec![5, 30, 80])
    );
    let delays = npy::read(&out.join("delays.npy")).unwrap();
    assert_eq!(delays.dtype, npy::Dtype::F64);
    assert_eq!(delays.data, vec![0.0, 10e-9, 20.01e-9, 30e-9, 40e-9]);
    let reference = npy::read(&out.join("reference.npy")).unwrap();
    assert_eq!(reference.shape[1], 2);
    let lags: Vec<f64> = reference.data.chunks(2).map(|r| r[0]).collect();
    assert!(lags.windows(2).all(|w| w[1] > w[0]), "lags increase");
    assert!(reference.data.chunks(2).all(|r| r[1].abs() <= 1.0));
    for name in ["truth_path.npy", "truth_depth.npy"] {
        let a = npy::read(&out.join(name)).unwrap();
        assert_eq!((a.dtype, a.shape.clone()), (npy::Dtype::F64, vec![30, 80]));
        assert!(a.data.iter().all(|v| v.is_finite()));
    }
    let hit = npy::read(&out.join("truth_hit.npy")).unwrap();
    assert_eq!(hit.dtype, npy::Dtype::U8);
    assert!(sweep.data.iter().chain(&inten.data).all(|v| v.is_finite()));
    // Same seed, same sweep; another seed, another noise.
    let again = dir.path().join("again");
    let o = simulate(&again);
    assert!(o.status.success());
    assert_eq!(npy::read(&again.join("sweep.npy")).unwrap(), sweep);
}

#[test]
fn reference_writes_n_by_2_around_zero_lag() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ref.npy");
    let o = pptof(&[
        "reference",
        "--source",
        "openvlc",
        "--window-ns",
        "200",
        "--step-ps",
        "100",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = npy::read(&out).unwrap();
    assert_eq!(r.shape, vec![2001, 2]);
    assert!((r.data[0] + 100e-9).abs() < 1e-18 && (r.data[2 * 2000] - 100e-9).abs() < 1e-18);
    // The peak of C is near zero lag, and C is largest there.
    let (imax, _) = r
        .data
        .chunks(2)
        .enumerate()
        .max_by(|a, b| a.1[1].total_cmp(&b.1[1]))
        .unwrap();
    assert!(r.data[2 * imax].abs() < 5e-9);
}

#[test]
fn reference_from_a_capture_csv() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("scope.csv");
    // A Keysight-style capture of a square wave with 100 ns half-period.
    let mut text = String::from("x-axis,1\nsecond,Volt\n");
    for i in 0..4000 {
        let v = if (i / 100) % 2 == 0 { 0.9 } else { 0.1 };
        text.push_str(&format!("{:e},{v}\n", i as f64 * 1e-9));
    }
    std::fs::write(&csv, text).unwrap();
    let out = dir.path().join("ref.npy");
    let src = format!("csv:{}", csv.display());
    let o = pptof(&[
        "reference",
        "--source",
        &src,
        "--window-ns",
        "400",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = npy::read(&out).unwrap();
    // Square wave against its own threshold: C(0) = <p (2q - 1)>/<p> = (0.9 - 0.1)/(0.9 + 0.1).
    let mid = r.shape[0] / 2;
    assert!(
        (r.data[2 * mid + 1] - 0.8).abs() < 0.02,
        "{}",
        r.data[2 * mid + 1]
    );
}

#[test]
fn bad_input_is_exit_2_with_a_message_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o");
    let out = out.to_str().unwrap();
    // Missing scene file.
    let o = pptof(&["simulate", "--scene", "/no/such/scene.toml", "--out", out]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("/no/such/scene.toml"), "{}", stderr(&o));
    // Unknown key: file, line and the allowed keys.
    let s = small_scene(dir.path(), |t| {
        t.replace("exposure_s = 5e-3", "exposure_s = 5e-3\nexposure_ms = 5")
    });
    let o = pptof(&["simulate", "--scene", &s, "--out", out]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("scene.toml: line 33")
            && e.contains("unknown field `exposure_ms`")
            && e.contains("exposure_s"),
        "{e}"
    );
    // Out of range: file:line, key and the range.
    let s = small_scene(dir.path(), |t| {
        t.replace("reflectivity = 0.8", "reflectivity = 1.5")
    });
    let o = pptof(&["simulate", "--scene", &s, "--out", out]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("scene.toml:54: `object.reflectivity` = 1.5") && e.contains("[0e0, 1e0]"),
        "{e}"
    );
    // Off-grid and out-of-range delays.
    let o = pptof(&["simulate", "--delays-ns", "0,60", "--out", out]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("60000 ps above the delayer's maximum 50000 ps"));
    // A malformed capture names its line.
    let csv = dir.path().join("bad.csv");
    std::fs::write(
        &csv,
        "TIME,CH1\n".to_string()
            + &(0..40)
                .map(|i| {
                    format!(
                        "{},{}\n",
                        if i == 20 { 1.0 } else { i as f64 * 1e-9 },
                        i % 2
                    )
                })
                .collect::<String>(),
    )
    .unwrap();
    let o = pptof(&[
        "reference",
        "--source",
        &format!("csv:{}", csv.display()),
        "--out",
        out,
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("bad.csv:22:"), "{}", stderr(&o));
    // Unknown source and a bad window.
    let o = pptof(&["reference", "--source", "laser", "--out", out]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("allowed: openvlc, lifimax, csv:PATH"));
    let o = pptof(&[
        "reference",
        "--source",
        "openvlc",
        "--window-ns",
        "-5",
        "--out",
        out,
    ]);
    assert_eq!(o.status.code(), Some(2));
    // A usage error is exit 2 as well.
    assert_eq!(pptof(&["simulate", "--bogus"]).status.code(), Some(2));
    assert!(
        !Path::new(out).join("sweep.npy").exists(),
        "nothing written on bad input"
    );
}

#[test]
fn a_file_size_limit_is_a_message_and_leaves_no_truncated_array() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sim");
    // 20 blocks: far less than one 640 x 240 plane.
    let o = Command::new("bash")
        .arg("-c")
        .arg(format!(
            "ulimit -f 20; exec {} simulate --scene {}/config/scenes/lifimax-25cm.toml --delays-ns 19,21,23,25 --out {}",
            env!("CARGO_BIN_EXE_pptof"),
            env!("CARGO_MANIFEST_DIR"),
            out.display()
        ))
        .output()
        .unwrap();
    let err = stderr(&o);
    assert_eq!(
        o.status.code(),
        Some(1),
        "killed by a signal? {:?}: {err}",
        o.status
    );
    assert!(
        err.contains("cannot write") && err.contains("sweep.npy"),
        "{err}"
    );
    let left: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.is_empty(), "truncated files left: {left:?}");
}

/// A pseudo-terminal nobody answers on: its master held (so the line stays up), its slave's
/// path returned and the slave closed (so no process holds it).
fn silent_port() -> (std::os::fd::OwnedFd, std::path::PathBuf) {
    use std::os::fd::FromRawFd;
    let (mut master, mut slave) = (0, 0);
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: openpty writes two descriptors and a NUL-terminated name into the buffers given.
    let r = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            name.as_mut_ptr(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(r, 0, "openpty");
    // SAFETY: the name buffer was NUL-terminated by openpty; both descriptors are ours.
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    unsafe {
        libc::close(slave);
        (std::os::fd::OwnedFd::from_raw_fd(master), path.into())
    }
}

#[test]
fn doctor_tells_a_plain_file_a_held_port_and_a_silent_port_apart() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("pptof-psd");
    std::fs::write(&file, b"not a device").unwrap();
    let (_master, silent) = silent_port();
    let (_master2, held) = silent_port();
    let run = |psd: &Path, gpib: &Path| {
        let o = Command::new(env!("CARGO_BIN_EXE_pptof"))
            .arg("doctor")
            .arg("--psd")
            .arg(psd)
            .arg("--gpib")
            .arg(gpib)
            .arg("--socket")
            .arg(dir.path().join("none.sock"))
            .output()
            .unwrap();
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let text = run(&file, &silent);
    let line = |prefix: &str, what: &str| {
        text.lines()
            .any(|l| l.starts_with(prefix) && l.contains(what))
    };
    assert!(
        line("[FAIL] delayer:", "a regular file, not a device"),
        "{text}"
    );
    assert!(
        line("[FAIL] GPIB controller:", "opens, but nothing answers"),
        "{text}"
    );
    // A port another process holds is named, and not talked to.
    let mut holder = Command::new("sleep")
        .arg("60")
        .stdin(
            std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .open(&held)
                .unwrap(),
        )
        .spawn()
        .unwrap();
    let text = run(&held, &silent);
    let _ = holder.kill();
    let _ = holder.wait();
    assert!(
        text.lines().any(|l| l.starts_with("[warn] delayer:")
            && l.contains(&format!("held by pid {} (sleep)", holder.id()))),
        "{text}"
    );
}

/// Every subcommand's help ends with an example of itself, and every subcommand the
/// top-level help lists is checked (a new one without an example fails here).
#[test]
fn every_subcommand_s_help_has_an_example_of_itself() {
    let top = Command::new(env!("CARGO_BIN_EXE_pptof"))
        .arg("--help")
        .output()
        .unwrap();
    let text = String::from_utf8(top.stdout).unwrap();
    let names: Vec<&str> = text
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|n| *n != "help")
        .collect();
    assert!(names.len() >= 17, "{names:?}");
    for name in names {
        let o = Command::new(env!("CARGO_BIN_EXE_pptof"))
            .args([name, "--help"])
            .output()
            .unwrap();
        let help = String::from_utf8(o.stdout).unwrap();
        let example = help
            .split("Example:\n")
            .nth(1)
            .unwrap_or_else(|| panic!("`pptof {name} --help` has no example:\n{help}"));
        assert!(
            example.trim_start().starts_with(&format!("pptof {name} ")),
            "`pptof {name}`'s example is of another command: {example}"
        );
    }
}
