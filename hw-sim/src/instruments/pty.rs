//! A simulated serial port: the master side of a pseudo-terminal, reached by drivers through
//! a stable symlink (as udev gives `/dev/pptof-psd`), which can be unplugged and replugged.
//!
//! The simulator keeps its own handle on the slave side in raw mode, so the port behaves
//! like a serial line from the start and the master never reads end-of-file while no driver
//! is connected. Unplugging closes both ends: the driver's next read or write fails as on a
//! vanished USB adapter. Replugging makes a new pair and points the symlink at it.

use nix::fcntl::{fcntl, FcntlArg, FdFlag};
use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
use nix::pty::{openpty, OpenptyResult};
use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};
use std::fs::File;
use std::io::Read;
use std::os::fd::AsFd;
use std::os::fd::OwnedFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

/// One pseudo-terminal pair.
#[derive(Debug)]
pub struct PtyPair {
    /// The simulator's end.
    pub master: File,
    /// Held open so the line stays up (and raw) without a driver.
    _slave: OwnedFd,
    /// The slave's device path, e.g. /dev/pts/3.
    pub slave_path: PathBuf,
}

impl PtyPair {
    /// A new pair, slave in raw mode.
    pub fn open() -> std::io::Result<PtyPair> {
        let OpenptyResult { master, slave } = openpty(None, None).map_err(std::io::Error::from)?;
        // openpty's descriptors are inherited by every program the process starts (a test
        // harness starts many), which would then hold the simulated port too.
        for fd in [&master, &slave] {
            fcntl(fd, FcntlArg::F_SETFD(FdFlag::FD_CLOEXEC)).map_err(std::io::Error::from)?;
        }
        let mut t = tcgetattr(&slave).map_err(std::io::Error::from)?;
        cfmakeraw(&mut t);
        tcsetattr(&slave, SetArg::TCSANOW, &t).map_err(std::io::Error::from)?;
        let slave_path = nix::unistd::ttyname(&slave).map_err(std::io::Error::from)?;
        Ok(PtyPair {
            master: File::from(master),
            _slave: slave,
            slave_path,
        })
    }
}

impl PtyPair {
    /// Bytes from the driver, waiting at most `timeout_ms`; `None` when nothing came (or the
    /// line is momentarily closed on the driver's side).
    pub fn read_some(&mut self, buf: &mut [u8], timeout_ms: u8) -> Option<usize> {
        let ready = {
            let mut fds = [PollFd::new(self.master.as_fd(), PollFlags::POLLIN)];
            poll(&mut fds, PollTimeout::from(timeout_ms)).unwrap_or(0) > 0
        };
        if !ready {
            return None;
        }
        match self.master.read(buf) {
            Ok(0) | Err(_) => {
                // No driver has the line open: the master reads EIO until one does.
                std::thread::sleep(std::time::Duration::from_millis(5));
                None
            }
            Ok(n) => Some(n),
        }
    }
}

/// Take one from a fault counter; true if it was set.
pub fn take_fault(c: &AtomicU32) -> bool {
    c.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |v| v.checked_sub(1))
        .is_ok()
}

/// Point `link` at `target`, replacing any previous link atomically.
pub fn relink(link: &Path, target: &Path) -> std::io::Result<()> {
    let tmp = link.with_extension("relink");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp)?;
    std::fs::rename(&tmp, link)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ports_descriptors_are_not_inherited_by_programs_started_later() {
        let p = PtyPair::open().unwrap();
        for fd in [p.master.as_fd(), p._slave.as_fd()] {
            let flags = FdFlag::from_bits_truncate(fcntl(fd, FcntlArg::F_GETFD).unwrap());
            assert!(flags.contains(FdFlag::FD_CLOEXEC));
        }
    }
}
