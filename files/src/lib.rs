//! Durable writes: every report, log, map and checkpoint vantage writes goes through
//! [`write_atomic`], so a reader (or a robot that lost power) finds the old file or the new
//! one, never a half-written one.
//!
//! The bytes go to a temp file beside the target (its name carries the process id, so two
//! processes writing one path never share a temp file), are flushed to the disk with
//! `fsync`, and the temp file is renamed over the target; the folder is synced too, so the
//! rename itself survives a crash.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// A write that did not happen: what was being done, to which path, and why.
#[derive(Debug, Error)]
#[error("{action} {}: {source}", path.display())]
pub struct WriteError {
    pub action: &'static str,
    pub path: PathBuf,
    #[source]
    pub source: std::io::Error,
}

fn err<'a>(action: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> WriteError + 'a {
    move |source| WriteError {
        action,
        path: path.to_owned(),
        source,
    }
}

/// The temp file [`write_atomic`] uses for `path`: hidden, beside it, named for this process.
pub fn temp_beside(path: &Path) -> PathBuf {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

/// Writes `bytes` to `path` atomically (temp file, fsync, rename, folder sync), creating
/// the folder if needed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    write_atomic_with(path, |tmp| {
        let mut f = File::create(tmp)?;
        f.write_all(bytes)
    })
}

/// As [`write_atomic`], for a writer that wants a path (a library that saves to a file):
/// `write` fills the temp file it is given; on its error the temp file is removed and the
/// target left as it was.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&Path) -> std::io::Result<()>,
) -> Result<(), WriteError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(err("creating", dir))?;
    let tmp = temp_beside(path);
    let written = write(&tmp)
        .map_err(err("writing", &tmp))
        .and_then(|()| {
            File::options()
                .write(true)
                .open(&tmp)
                .and_then(|f| f.sync_all())
                .map_err(err("syncing", &tmp))
        })
        .and_then(|()| std::fs::rename(&tmp, path).map_err(err("renaming into place", path)));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return written;
    }
    // the rename is durable once the folder's entry is; a folder that cannot be opened for
    // syncing (some filesystems) still holds the whole file
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_whole_files_and_replaces_old_ones() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/report.json");
        write_atomic(&path, b"first").unwrap();
        write_atomic(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        // no temp file is left beside it
        let names: Vec<_> = std::fs::read_dir(path.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("report.json")]);
    }

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("policy.safetensors");
        write_atomic(&path, b"old").unwrap();
        let e = write_atomic_with(&path, |tmp| {
            std::fs::write(tmp, b"half")?;
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert!(!temp_beside(&path).exists());
        let msg = e.to_string();
        assert!(
            msg.contains("writing") && msg.contains("disk full"),
            "{msg}"
        );
    }

    #[test]
    fn an_unwritable_place_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("a-file");
        std::fs::write(&file, b"x").unwrap();
        // a folder that is a file cannot be created
        let e = write_atomic(&file.join("inside.json"), b"y").unwrap_err();
        assert!(e.to_string().contains("a-file"), "{e}");
    }

    #[test]
    fn the_temp_name_carries_the_process_id() {
        let t = temp_beside(Path::new("/x/log.jsonl"));
        assert_eq!(
            t,
            PathBuf::from(format!("/x/.log.jsonl.tmp-{}", std::process::id()))
        );
    }
}
