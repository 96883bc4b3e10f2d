//! Files replaced in one step: written to a sibling temporary and renamed
//! into place, so a reader (or a rerun after a kill) sees the old file or
//! the new one, never a torn one.

use std::io;
use std::path::{Path, PathBuf};

/// The sibling a write to `path` goes through first (`<name>.tmp`). A run
/// killed mid-write leaves it behind; the next writer may delete it.
pub fn temporary_for(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Writes `bytes` to `path` atomically. On failure (e.g. a full disk) the
/// temporary is removed and an earlier `path` is left as it was.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let tmp = temporary_for(path);
    let written = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("table.csv");
        std::fs::write(&path, "old").unwrap();
        write_atomic(&path, b"new").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        assert!(!temporary_for(&path).exists());
        assert_eq!(temporary_for(&path), dir.path().join("table.csv.tmp"));
    }

    #[test]
    fn a_failed_write_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        // The target is a directory: the rename fails.
        let path = dir.path().join("sub");
        std::fs::create_dir(&path).unwrap();
        std::fs::write(path.join("keep"), "x").unwrap();
        assert!(write_atomic(&path, b"new").is_err());
        assert!(path.join("keep").exists());
        assert!(!temporary_for(&path).exists());
    }
}
