//! Atomic file writes: a file is written under a temporary name beside its final path, then
//! renamed over it, so that a reader (or a run interrupted mid-write) sees either the old file
//! or the new one, never half of one. Every writer of the run directory, checkpoints, replay
//! files, reports, plots and videos goes through here.

use std::io;
use std::path::{Path, PathBuf};

/// The temporary name an atomic write of `path` goes through, in the same directory: hidden
/// (a leading dot), with this process's id (two writers never share one) and the final
/// extension kept, for writers that pick the format by it: `.compare.tmp-PID.png` for
/// `compare.png`, `.summary.tmp-PID.json`, `.NAME.tmp-PID` for a name without extension.
pub fn temp_path(path: &Path) -> io::Result<PathBuf> {
    let stem = path
        .file_stem()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "not a file path"))?;
    let pid = std::process::id();
    let name = match path.extension() {
        Some(ext) => format!(
            ".{}.tmp-{pid}.{}",
            stem.to_string_lossy(),
            ext.to_string_lossy()
        ),
        None => format!(".{}.tmp-{pid}", stem.to_string_lossy()),
    };
    Ok(path.with_file_name(name))
}

/// Writes `path` atomically with `write`, which gets the temporary path to write to. On
/// failure the temporary file is removed and `path` is left as it was.
pub fn write_with<E>(path: &Path, write: impl FnOnce(&Path) -> Result<(), E>) -> Result<(), E>
where
    E: From<io::Error>,
{
    let tmp = temp_path(path)?;
    let result = write(&tmp).and_then(|()| std::fs::rename(&tmp, path).map_err(E::from));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes `bytes` to `path` atomically.
pub fn write(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_with(path, |tmp| std::fs::write(tmp, bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_replaces_the_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.json");
        write(&p, b"old").unwrap();
        write(&p, b"new").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("a.json")]);
    }

    #[test]
    fn a_failed_write_keeps_the_old_file_and_removes_the_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.csv");
        write(&p, b"kept").unwrap();
        let r: io::Result<()> = write_with(&p, |tmp| {
            std::fs::write(tmp, b"half")?;
            Err(io::Error::other("disk full"))
        });
        assert_eq!(r.unwrap_err().to_string(), "disk full");
        assert_eq!(std::fs::read(&p).unwrap(), b"kept");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        // The extension stays last, for writers that choose the format by it.
        let t = temp_path(&dir.path().join("compare.png")).unwrap();
        let name = t.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            name.starts_with(".compare.tmp-") && name.ends_with(".png"),
            "{name}"
        );
        assert_eq!(t.parent(), Some(dir.path()));
        // A path without a file name cannot be written.
        assert!(write(Path::new("/"), b"x").is_err());
    }
}
