//! `pptof doctor`: why "device not found" or "permission denied". Checks, line by line, the
//! board on the USB bus, the two serial instruments behind their udev names, the udev rules,
//! the `pptof` group and this user's membership, and the daemon behind its socket; each
//! failure says what to do. Exit code 0 when nothing failed, 1 otherwise.

use super::CliError;
use crate::daemon::groups::groups;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The daemon's socket.
    #[arg(long, default_value = crate::daemon::config::DEFAULT_SOCKET)]
    socket: PathBuf,
    /// The delayer's device path.
    #[arg(long, default_value = "/dev/pptof-psd")]
    psd: PathBuf,
    /// The GPIB controller's device path.
    #[arg(long, default_value = "/dev/pptof-gpib")]
    gpib: PathBuf,
    /// Where the udev rules are installed.
    #[arg(long, default_value = "/etc/udev/rules.d/70-pptof.rules")]
    rules: PathBuf,
    /// The group that owns the devices and the socket.
    #[arg(long, default_value = "pptof")]
    group: String,
}

/// The udev rules this version ships (udev/70-pptof.rules).
pub const UDEV_RULES: &str = include_str!("../../udev/70-pptof.rules");

fn group_name(gid: u32) -> String {
    groups()
        .into_iter()
        .find(|g| g.1 == gid)
        .map_or(gid.to_string(), |g| g.0)
}

fn user_name(uid: u32) -> String {
    std::fs::read_to_string("/etc/passwd")
        .unwrap_or_default()
        .lines()
        .find_map(|l| {
            let f: Vec<&str> = l.split(':').collect();
            (f.len() > 2 && f[2].parse() == Ok(uid)).then(|| f[0].to_string())
        })
        .unwrap_or_else(|| uid.to_string())
}

/// This process's uid and supplementary plus effective group ids (/proc/self/status).
fn identity() -> (u32, Vec<u32>) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| -> Vec<u32> {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .map(|rest| {
                rest.split_whitespace()
                    .filter_map(|x| x.parse().ok())
                    .collect()
            })
            .unwrap_or_default()
    };
    let uid = field("Uid:").get(1).copied().unwrap_or(u32::MAX);
    let mut gids = field("Groups:");
    gids.extend(field("Gid:").get(1));
    (uid, gids)
}

struct Report {
    failed: usize,
}

impl Report {
    fn ok(&mut self, what: String) {
        println!("[ ok ] {what}");
    }
    fn warn(&mut self, what: String, fix: &str) {
        println!("[warn] {what}\n       -> {fix}");
    }
    fn fail(&mut self, what: String, fix: &str) {
        self.failed += 1;
        println!("[FAIL] {what}\n       -> {fix}");
    }
}

/// Owner, group and mode of a device node, and whether this user can open it.
fn device(r: &mut Report, label: &str, path: &Path, group: &str) {
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) => {
            r.fail(
                format!("{label}: {} is not there ({e})", path.display()),
                "plug the adapter in; if it is, install the udev rules (README, \"Install\") so it gets this name, then `sudo udevadm control --reload && sudo udevadm trigger`",
            );
            return;
        }
    };
    let target = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_owned());
    let desc = format!(
        "{label}: {} -> {} (owner {}, group {}, mode {:o})",
        path.display(),
        target.display(),
        user_name(meta.uid()),
        group_name(meta.gid()),
        meta.mode() & 0o777
    );
    if group_name(meta.gid()) != group {
        r.warn(
            format!("{desc}: not in group {group}, so the udev rules were not applied to it"),
            "sudo udevadm control --reload && sudo udevadm trigger (or replug it)",
        );
    }
    if meta.mode() & 0o002 != 0 {
        r.warn(
            desc.clone(),
            "the node is world-writable: the shipped rules give group access only (MODE=\"0660\")",
        );
    }
    match std::fs::OpenOptions::new().read(true).write(true).open(path) {
        Ok(_) => r.ok(format!("{desc}: opens read-write")),
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => r.fail(
            format!("{desc}: permission denied"),
            &format!(
                "the node should belong to group {group} with mode 0660 (udev rules), and you should be in {group}: see the group lines below"
            ),
        ),
        Err(e) => r.fail(
            format!("{desc}: cannot open: {e}"),
            "another program may hold it (`fuser -v` the node): stop it, e.g. ModemManager, which the rules keep off",
        ),
    }
}

pub fn run(a: Args) -> Result<(), CliError> {
    let mut r = Report { failed: 0 };
    // The board.
    match crate::device::pmd::usb::context() {
        Err(e) => r.fail(
            format!("USB: libusb is unavailable: {e}"),
            "run on the lab PC with the board attached; in a container, pass /dev/bus/usb",
        ),
        Ok(ctx) => match crate::device::pmd::usb::list(&ctx, &crate::device::pmd::usb::KNOWN_IDS) {
            Err(e) => r.fail(format!("USB: cannot list devices: {e}"), "check that /dev/bus/usb is readable"),
            Ok(found) if found.is_empty() => r.fail(
                "PMD board: none on the USB bus".into(),
                "check the board's power and cable; `lsusb` should list 1c28:c040 (or another id of pmd's)",
            ),
            Ok(found) => {
                for b in found {
                    let label = format!("PMD board {:04x}:{:04x} ({})", b.vid, b.pid, b.name);
                    device(&mut r, &label, Path::new(&b.node()), &a.group);
                }
            }
        },
    }
    device(&mut r, "delayer", &a.psd, &a.group);
    device(&mut r, "GPIB controller", &a.gpib, &a.group);
    // The udev rules.
    match std::fs::read_to_string(&a.rules) {
        Ok(text) if text == UDEV_RULES => r.ok(format!("udev rules: {} is this version's", a.rules.display())),
        Ok(_) => r.warn(
            format!("udev rules: {} differs from this version's udev/70-pptof.rules", a.rules.display()),
            "copy the shipped file over it, then `sudo udevadm control --reload && sudo udevadm trigger`",
        ),
        Err(_) => r.fail(
            format!("udev rules: {} is not installed", a.rules.display()),
            "sudo install -m 644 udev/70-pptof.rules /etc/udev/rules.d/ && sudo udevadm control --reload && sudo udevadm trigger",
        ),
    }
    // The group.
    let (uid, gids) = identity();
    let me = user_name(uid);
    match groups().into_iter().find(|g| g.0 == a.group) {
        None => r.fail(
            format!("group {}: does not exist", a.group),
            &format!(
                "sudo groupadd --system {} (or install systemd/pptof.sysusers)",
                a.group
            ),
        ),
        Some((_, gid, members)) => {
            if uid == 0 || gids.contains(&gid) {
                r.ok(format!("group {}: {me} is in it", a.group));
            } else if members.contains(&me) {
                r.fail(
                    format!(
                        "group {}: {me} was added but this session predates it",
                        a.group
                    ),
                    "log out and in again (or `newgrp pptof`)",
                );
            } else {
                r.fail(
                    format!("group {}: {me} is not in it", a.group),
                    &format!("sudo usermod -aG {} {me}, then log in again", a.group),
                );
            }
        }
    }
    // The daemon.
    match crate::socket::client::Client::connect(&a.socket).and_then(|mut c| c.status()) {
        Ok(s) => {
            r.ok(format!(
                "pptofd {} on {}: backend {}, {:?}, sweep {}, {} depth frames, {} drops (board {}, stage {}, clients {})",
                s.version,
                a.socket.display(),
                s.backend,
                s.state,
                s.sweep.as_deref().unwrap_or("none"),
                s.counters.depth_frames,
                s.counters.board_drops + s.counters.stage_drops + s.counters.client_drops,
                s.counters.board_drops,
                s.counters.stage_drops,
                s.counters.client_drops
            ));
            if let Some(f) = s.last_fault.filter(|f| !f.recovered) {
                r.fail(
                    format!("pptofd reports a fault ({}): {}", f.kind, f.message),
                    "see `journalctl -u pptofd` for the sequence of events",
                );
            }
        }
        Err(e) => r.fail(
            format!("pptofd: {e}"),
            "sudo systemctl start pptofd; `journalctl -u pptofd -e` says why it stopped",
        ),
    }
    if r.failed > 0 {
        println!("{} check(s) failed", r.failed);
        return Err(CliError::Failed(String::new()));
    }
    println!("all checks passed");
    Ok(())
}
