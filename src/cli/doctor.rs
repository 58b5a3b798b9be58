//! `pptof doctor`: why "device not found" or "permission denied". Checks, line by line, the
//! board on the USB bus (or, with `--royale`, the camera through pmd's SDK and its access
//! level), the two serial instruments behind their udev names (and asks each
//! who it is, unless another program holds its port), the udev rules,
//! the `pptof` group and this user's membership, and the daemon behind its socket; each
//! failure says what to do. Exit code 0 when nothing failed, 1 otherwise.

use super::CliError;
use crate::daemon::groups::groups;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The daemon's socket.
    #[arg(long, env = "PPTOF_SOCKET", default_value = crate::daemon::config::DEFAULT_SOCKET)]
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
    /// Check the camera through pmd's Royale SDK instead of the USB bus.
    #[arg(long)]
    royale: bool,
    /// With --royale: the libroyale.so (default: the SDK's usual places).
    #[arg(long, requires = "royale")]
    royale_library: Option<PathBuf>,
    /// With --royale: Royale's activation code (PPTOF_ROYALE_CODE keeps it off the
    /// command line).
    #[arg(
        long,
        requires = "royale",
        env = "PPTOF_ROYALE_CODE",
        hide_env_values = true
    )]
    activation_code: Option<String>,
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

/// What an instrument answered when asked who it is: `Ok(who)`, or why it did not.
enum Answer {
    Is(String),
    /// Nothing came back in time.
    Silent(String),
    /// Something came back, not what this instrument says.
    Stranger(String),
    /// The port could not be opened.
    Unopened(String),
}

/// Ask the delayer who it is: echo on (`SE1`) and its maximum delay (`RMD`).
fn ask_delayer(path: &Path) -> Answer {
    use crate::device::psd::{Psd, PsdError};
    match Psd::open(path, 115_200) {
        Ok(p) => Answer::Is(format!("a delayer, maximum delay {} ps", p.max_ps())),
        Err(e @ PsdError::Timeout { .. }) => Answer::Silent(e.to_string()),
        Err(e @ PsdError::Open { .. }) => Answer::Unopened(e.to_string()),
        Err(e) => Answer::Stranger(e.to_string()),
    }
}

/// Ask the GPIB controller who it is (`++ver`).
fn ask_controller(path: &Path) -> Answer {
    use crate::device::prologix::{GpibError, Prologix};
    match Prologix::open(path, 115_200).and_then(|mut p| p.version()) {
        Ok(v) if v.to_ascii_lowercase().contains("gpib") => Answer::Is(v.trim().to_string()),
        Ok(v) => Answer::Stranger(format!("`++ver` answered {:?}", v.trim())),
        Err(e @ GpibError::Timeout { .. }) => Answer::Silent(e.to_string()),
        Err(e @ GpibError::Open { .. }) => Answer::Unopened(e.to_string()),
        Err(e) => Answer::Stranger(e.to_string()),
    }
}

/// Ask a PMD board who it is: its device info (wire format, firmware, sensor size) and its
/// chip id, as the driver checks them on opening. `b` is the board of that usbfs node.
fn ask_board(b: &crate::device::pmd::usb::FoundBoard) -> Answer {
    use crate::device::pmd::{driver::PmdBoard, usb};
    let ctx = match usb::context() {
        Ok(c) => c,
        Err(e) => return Answer::Unopened(e.to_string()),
    };
    let link = match usb::RusbLink::open(&ctx, &[(b.vid, b.pid, b.name)]) {
        Ok(l) => l,
        Err(e) => return Answer::Unopened(e.to_string()),
    };
    match PmdBoard::open(link) {
        Ok(board) => {
            let i = board.info;
            Answer::Is(format!(
                "an IRS2877C board: wire format {}, firmware {:#06x}, {} x {} pixels",
                i.protocol, i.firmware, i.width, i.height
            ))
        }
        Err(
            e @ crate::device::pmd::driver::BoardError::Usb(
                crate::device::pmd::link::UsbError::Timeout,
            ),
        ) => Answer::Silent(e.to_string()),
        Err(e) => Answer::Stranger(e.to_string()),
    }
}

/// The other processes that have `path` open ("pid 812 (pptofd)"), from /proc/*/fd; those
/// whose descriptors this user may not read are not seen.
fn holders(path: &Path) -> Vec<String> {
    let Ok(target) = std::fs::canonicalize(path) else {
        return Vec::new();
    };
    let me = std::process::id();
    let mut found = Vec::new();
    let Ok(procs) = std::fs::read_dir("/proc") else {
        return found;
    };
    for p in procs.flatten() {
        let Some(pid) = p.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        if pid == me {
            continue;
        }
        let Ok(fds) = std::fs::read_dir(p.path().join("fd")) else {
            continue;
        };
        if fds
            .flatten()
            .any(|fd| std::fs::read_link(fd.path()).is_ok_and(|l| l == target))
        {
            let comm = std::fs::read_to_string(p.path().join("comm")).unwrap_or_default();
            found.push(format!("pid {pid} ({})", comm.trim()));
        }
    }
    found
}

/// Owner, group and mode of a device node, whether this user can open it, and (with
/// `ask`) who answers on it: a plain file, a port another program holds and a port where
/// nothing answers are told apart.
fn device(
    r: &mut Report,
    label: &str,
    path: &Path,
    group: &str,
    ask: Option<&dyn Fn(&Path) -> Answer>,
) {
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
    if meta.file_type().is_file() {
        r.fail(
            format!("{desc}: a regular file, not a device"),
            "a file left where the device's udev name should be: remove it, then replug the adapter",
        );
        return;
    }
    match std::fs::OpenOptions::new().read(true).write(true).open(path) {
        Ok(f) => {
            drop(f);
            let Some(ask) = ask else {
                r.ok(format!("{desc}: opens read-write"));
                return;
            };
            // Never talk to a port another program uses: the two would garble each other.
            let held = holders(path);
            if !held.is_empty() {
                r.warn(
                    format!("{desc}: held by {}, so not asked who it is", held.join(", ")),
                    "expected while pptofd runs (it holds its instruments); otherwise stop the program that holds it",
                );
                return;
            }
            match ask(path) {
                Answer::Is(who) => r.ok(format!("{desc}: answers as {who}")),
                Answer::Silent(e) => r.fail(
                    format!("{desc}: opens, but nothing answers ({e})"),
                    "is the instrument powered and cabled to this adapter, at 115200 baud (8N1)?",
                ),
                Answer::Stranger(e) => r.fail(
                    format!("{desc}: something answers, but not this instrument ({e})"),
                    "the udev name may point at another adapter: check the serial numbers in the rules",
                ),
                Answer::Unopened(e) if e.contains("busy") || e.contains("Busy") => r.warn(
                    format!("{desc}: held by another program ({e})"),
                    "expected while pptofd runs; otherwise `fuser -v` the node names the holder",
                ),
                Answer::Unopened(e) => r.fail(
                    format!("{desc}: cannot open as a serial port ({e})"),
                    "is it a serial adapter? (`udevadm info` the node)",
                ),
            }
        }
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

/// The camera through pmd's SDK: the library and its symbols, the cameras it lists, and
/// each one's access level (raw data needs 2).
fn royale(r: &mut Report, a: &Args) {
    let library = crate::device::royale::library_path(a.royale_library.as_deref());
    use crate::device::royale::RoyaleError;
    match crate::device::royale::survey(&library, a.activation_code.as_deref()) {
        Err(e @ RoyaleError::Library { .. }) => r.fail(
            format!("Royale: {e}"),
            "install pmd's Royale SDK from the kit's medium, or name its libroyale.so with --royale-library",
        ),
        Err(e @ RoyaleError::Symbol { .. }) => r.fail(
            format!("Royale: {e}"),
            "this pptof needs Royale 3.x (CAPI 31000); install that SDK version",
        ),
        Err(e) => r.fail(format!("Royale: {e}"), "see `pptof board --royale`"),
        Ok(found) if found.is_empty() => r.fail(
            format!("Royale ({}): no camera connected", library.display()),
            "check the board's power and cable, and that pmd's udev rules let this user open it",
        ),
        Ok(found) => {
            r.ok(format!("Royale: {} loaded", library.display()));
            for f in found {
                if f.access_level >= 2 {
                    r.ok(format!(
                        "Royale camera {}: access level {}, use cases {}",
                        f.id,
                        f.access_level,
                        f.use_cases.join(", ")
                    ));
                } else {
                    r.fail(
                        format!(
                            "Royale camera {}: access level {}, raw data needs 2",
                            f.id, f.access_level
                        ),
                        "give the activation code pmd sent with the kit: --activation-code or PPTOF_ROYALE_CODE (and [royale] activation_code_file in the daemon's config)",
                    );
                }
            }
        }
    }
}

pub fn run(a: Args) -> Result<(), CliError> {
    let mut r = Report { failed: 0 };
    if simulated_bench_only(&a) {
        r.ok(format!(
            "bench: pptofd on {} runs the simulated bench (backend sim): its delayer, \
             generator and board are in its process, so there is no device, udev rule or \
             group to check (name one with --psd, --gpib, --rules or --royale to check it \
             anyway)",
            a.socket.display()
        ));
        return daemon_checks(r, &a);
    }
    // The board.
    if a.royale {
        royale(&mut r, &a);
    } else {
        usb_board(&mut r, &a);
    }
    checks_after_the_camera(r, &a)
}

/// The board on the USB bus, each one asked who it is.
fn usb_board(r: &mut Report, a: &Args) {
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
                    let ask = |_: &Path| ask_board(&b);
                    device(r, &label, Path::new(&b.node()), &a.group, Some(&ask));
                }
            }
        },
    }
}

/// The serial instruments, the udev rules, the group and the daemon.
fn checks_after_the_camera(mut r: Report, a: &Args) -> Result<(), CliError> {
    device(&mut r, "delayer", &a.psd, &a.group, Some(&ask_delayer));
    device(
        &mut r,
        "GPIB controller",
        &a.gpib,
        &a.group,
        Some(&ask_controller),
    );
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
    daemon_checks(r, a)
}

/// Whether the checks are of a daemon on the simulated bench alone: it answers with
/// backend `sim`, and no device was named on the command line (each is its default).
fn simulated_bench_only(a: &Args) -> bool {
    let defaults = a.psd == Path::new("/dev/pptof-psd")
        && a.gpib == Path::new("/dev/pptof-gpib")
        && a.rules == Path::new("/etc/udev/rules.d/70-pptof.rules")
        && !a.royale;
    defaults
        && pptof_client::Client::connect(&a.socket)
            .and_then(|mut c| c.status())
            .is_ok_and(|s| s.backend == "sim")
}

/// The daemon's own checks: it answers, no fault stands, it is calibrated; then the
/// verdict.
fn daemon_checks(mut r: Report, a: &Args) -> Result<(), CliError> {
    match pptof_client::Client::connect(&a.socket).and_then(|mut c| c.status()) {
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
            let cal = &s.calibration;
            if cal.calibrated {
                r.ok(format!("calibration: {}", cal.summary()));
            } else {
                r.fail(
                    format!(
                        "calibration: {}",
                        cal.note.as_deref().unwrap_or("uncalibrated")
                    ),
                    "pptof calibrate --live --plane PLANE.toml (docs/calibrate.md)",
                );
            }
            if let Some(note) = &s.sweep_note {
                r.warn(
                    note.clone(),
                    "docs/depth.md, \"A sweep that cannot reach depth on its bench\"",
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

#[cfg(test)]
mod tests {
    use super::*;
    use hw_sim::instruments::{prologix::PrologixSim, psd::PsdSim};

    #[test]
    fn each_instrument_answers_as_itself_and_not_as_the_other() {
        let dir = tempfile::tempdir().unwrap();
        let psd = PsdSim::spawn(&dir.path().join("psd"), 115_200).unwrap();
        let gpib = PrologixSim::spawn(&dir.path().join("gpib"), 10).unwrap();
        match ask_delayer(psd.path()) {
            Answer::Is(who) => assert!(who.contains("maximum delay"), "{who}"),
            _ => panic!("the delayer did not answer as one"),
        }
        match ask_controller(gpib.path()) {
            Answer::Is(who) => assert!(who.contains("GPIB"), "{who}"),
            _ => panic!("the controller did not answer as one"),
        }
        assert!(!matches!(ask_delayer(gpib.path()), Answer::Is(_)));
        assert!(!matches!(ask_controller(psd.path()), Answer::Is(_)));
    }

    #[test]
    fn a_process_holding_a_port_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("held");
        std::fs::write(&path, b"").unwrap();
        // This process is left out (doctor never names itself); a child holding it is seen.
        let _mine = std::fs::File::open(&path).unwrap();
        assert!(holders(&path).is_empty());
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .stdin(std::fs::File::open(&path).unwrap())
            .spawn()
            .unwrap();
        let t0 = std::time::Instant::now();
        let found = loop {
            let h = holders(&path);
            if !h.is_empty() || t0.elapsed().as_secs() > 5 {
                break h;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        let _ = child.kill();
        let _ = child.wait();
        assert_eq!(found, vec![format!("pid {} (sleep)", child.id())]);
    }
}
