//! What a lab PC installs: the udev rules and the unit grant group access only, and
//! systemd reads the unit without a complaint.

#[test]
fn the_udev_rules_and_the_unit_grant_group_access_only() {
    let rules = pptof::cli::doctor_rules();
    let entries: Vec<&str> = rules
        .lines()
        .filter(|l| l.starts_with("SUBSYSTEM=="))
        .collect();
    assert!(entries.len() >= 7);
    for e in &entries {
        assert!(
            e.contains("MODE=\"0660\"") && e.contains("GROUP=\"pptof\""),
            "{e}"
        );
        assert!(e.contains("TAG+=\"systemd\""), "{e}");
        if e.contains("SUBSYSTEM==\"tty\"") {
            assert!(e.contains("ENV{ID_MM_DEVICE_IGNORE}=\"1\""), "{e}");
        }
    }
    assert!(rules.contains("SYMLINK+=\"pptof-psd\"") && rules.contains("SYMLINK+=\"pptof-gpib\""));
    let unit = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/systemd/pptofd.service"
    ))
    .unwrap();
    for key in [
        "Type=notify",
        "WatchdogSec=",
        "RuntimeDirectory=pptof",
        "User=pptof",
        "Group=pptof",
        "ProtectSystem=strict",
        "NoNewPrivileges=yes",
        "PrivateTmp=yes",
        "DeviceAllow=char-usb_device rw",
        "DeviceAllow=char-ttyUSB rw",
        "Restart=on-failure",
    ] {
        assert!(unit.lines().any(|l| l.starts_with(key)), "{key} missing");
    }
    // The unit starts the daemon on the config the README installs.
    assert!(unit.contains("ExecStart=/usr/local/bin/pptofd --config /etc/pptof/pptofd.toml"));
}

/// The unit as systemd reads it: `systemd-analyze verify` (Debian's systemd, which
/// scripts/setup-debian-tests installs) on a copy whose ExecStart names an executable that exists
/// here, since the daemon is not installed, prints nothing: no unknown key, no value it
/// ignores (it reports those on stderr and still exits 0).
#[test]
fn systemd_reads_the_unit_without_a_complaint() {
    let unit = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/systemd/pptofd.service"
    ))
    .unwrap();
    let copy = unit.replace("ExecStart=/usr/local/bin/pptofd", "ExecStart=/bin/true");
    assert_ne!(copy, unit, "the unit's ExecStart moved");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pptofd.service");
    std::fs::write(&path, copy).unwrap();
    let out = std::process::Command::new("systemd-analyze")
        .arg("verify")
        .arg(&path)
        .output()
        .expect(
            "systemd-analyze (Debian's systemd package; scripts/setup-debian-tests installs it)",
        );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stderr.trim().is_empty(),
        "systemd-analyze verify: {}\n{stderr}",
        out.status
    );
}

/// Most exposure `systemd-analyze security` may rate the unit at (0 safest, 10 least).
const MAX_EXPOSURE: f64 = 2.0;

/// The unit's own exposure as systemd rates it offline, read from its closing line
/// ("Overall exposure level for pptofd.service: 1.1 OK").
#[test]
fn systemd_rates_the_unit_exposure_at_most_two() {
    let unit = concat!(env!("CARGO_MANIFEST_DIR"), "/systemd/pptofd.service");
    let out = std::process::Command::new("systemd-analyze")
        .args(["security", "--offline=true", "--no-pager", unit])
        .output()
        .expect(
            "systemd-analyze (Debian's systemd package; scripts/setup-debian-tests installs it)",
        );
    let text = String::from_utf8_lossy(&out.stdout);
    let level: f64 = text
        .lines()
        .find_map(|l| l.split("Overall exposure level for pptofd.service:").nth(1))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| {
            panic!(
                "no exposure level in:\n{text}\n{}",
                String::from_utf8_lossy(&out.stderr)
            )
        });
    assert!(
        level <= MAX_EXPOSURE,
        "exposure {level} > {MAX_EXPOSURE}:\n{text}"
    );
    // What the daemon needs stays granted.
    let unit = std::fs::read_to_string(unit).unwrap();
    assert!(unit.contains("LimitRTPRIO=10") && !unit.contains("RestrictRealtime=yes"));
    assert!(!unit.contains("systemd-udev-settle"), "deprecated");
}
