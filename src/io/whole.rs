//! Files written whole or not at all: beside their name first (`.NAME.partial`), renamed
//! over it once complete, so a full disk, a file-size limit or a kill part way leaves the
//! old file (or none), never a truncated one that a reader would take for the whole.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Write `path` through `write`, which gets a buffered writer on the partial file; the
/// partial file is removed if anything fails.
pub fn write_whole(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let part = partial_path(path);
    let written = (|| {
        let mut f = BufWriter::new(File::create(&part)?);
        write(&mut f)?;
        f.flush()?;
        drop(f);
        std::fs::rename(&part, path)
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&part);
    }
    written
}

/// Where `path` is written before it is renamed: `.NAME.partial` beside it.
pub fn partial_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.partial"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A write that fails part way keeps the old file and leaves no partial one; one that
    /// succeeds replaces it.
    #[test]
    fn a_failed_write_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cloud.ply");
        std::fs::write(&p, b"old").unwrap();
        let e = write_whole(&p, |f| {
            f.write_all(b"new, but")?;
            Err(std::io::Error::other("disk full"))
        });
        assert!(e.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert!(!partial_path(&p).exists());
        write_whole(&p, |f| f.write_all(b"new")).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        assert!(!partial_path(&p).exists());
    }
}
