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
/// scripts/setup-debian installs) on a copy whose ExecStart names an executable that exists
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
        .expect("systemd-analyze (Debian's systemd package; scripts/setup-debian installs it)");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stderr.trim().is_empty(),
        "systemd-analyze verify: {}\n{stderr}",
        out.status
    );
}
