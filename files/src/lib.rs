//! Durable writes: every report, log, map and checkpoint vantage writes goes through
//! [`write_atomic`], so a reader (or a robot that lost power) finds the old file or the new
//! one, never a half-written one.
//!
//! The bytes go to a temp file beside the target (its name carries the process id, so two
//! processes writing one path never share a temp file), are flushed to the disk with
//! `fsync`, and the temp file is renamed over the target; the folder is synced too, so the
//! rename itself survives a crash. The temp file is created fresh (`O_EXCL`, `O_NOFOLLOW`):
//! a symlink planted at its name is removed, never followed, so a shared output folder
//! cannot redirect a write elsewhere.
//!
//! Names that come from a config or a label (an agent's name, a scene's) are joined to
//! their output folder with [`inside`], which refuses any that would leave it.

use std::fs::File;
use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Component, Path, PathBuf};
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

/// A name that would take a file out of its output folder.
#[derive(Debug, Error)]
#[error("{name:?} would be written outside {}: {why}; a name inside an output folder must be a relative path without `..`", dir.display())]
pub struct EscapeError {
    pub name: PathBuf,
    pub dir: PathBuf,
    pub why: &'static str,
}

/// Why `name` may not be used as a path below a folder, if it may not.
pub fn escapes(name: &Path) -> Option<&'static str> {
    if name.as_os_str().is_empty() {
        return Some("it is empty");
    }
    for c in name.components() {
        match c {
            Component::RootDir | Component::Prefix(_) => return Some("it is an absolute path"),
            Component::ParentDir => return Some("it contains `..`"),
            Component::CurDir | Component::Normal(_) => {}
        }
    }
    None
}

/// `dir/name`, refused when `name` is absolute or climbs out with `..`.
pub fn inside(dir: &Path, name: impl AsRef<Path>) -> Result<PathBuf, EscapeError> {
    let name = name.as_ref();
    match escapes(name) {
        Some(why) => Err(EscapeError {
            name: name.to_owned(),
            dir: dir.to_owned(),
            why,
        }),
        None => Ok(dir.join(name)),
    }
}

/// A new, empty temp file at `tmp`: whatever was at that name before (a stale temp of a
/// killed process that had this pid, or a planted symlink) is removed first, and the open
/// neither follows a symlink nor accepts an existing file.
fn create_temp(tmp: &Path) -> std::io::Result<File> {
    match std::fs::remove_file(tmp) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    File::options()
        .write(true)
        .create_new(true)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(tmp)
}

/// Test-only fault point: with `VANTAGE_FAULT_PAUSE_BEFORE_RENAME=NAME` (or `NAME#K`, the
/// K-th write of that name in this process), a write of a file called NAME stops after its
/// temp file is written and synced, just before the rename, prints `fault point: paused
/// before renaming PATH` on stderr and waits there for ever, so a test can kill the
/// process mid-write every time. Unset, it costs one environment lookup per file written.
fn fault_point(path: &Path) {
    static SEEN: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let Some(spec) = std::env::var_os("VANTAGE_FAULT_PAUSE_BEFORE_RENAME") else {
        return;
    };
    let spec = spec.to_string_lossy();
    let (name, nth) = match spec.rsplit_once('#') {
        Some((name, k)) => (name, k.parse::<u64>().unwrap_or(1)),
        None => (spec.as_ref(), 1),
    };
    if path.file_name().and_then(|n| n.to_str()) != Some(name) {
        return;
    }
    if SEEN.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1 == nth {
        eprintln!("fault point: paused before renaming {}", path.display());
        loop {
            std::thread::sleep(std::time::Duration::from_secs(3600));
        }
    }
}

/// Removes the temp files that killed writers left in `dir` (`.NAME.tmp-PID` of a process
/// that no longer runs); a run calls it on its output folder when it starts. Returns how
/// many it removed.
pub fn remove_stale_temps(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name
            .to_str()
            .filter(|n| n.starts_with('.'))
            .and_then(|n| n.rsplit_once(".tmp-"))
            .and_then(|(_, pid)| pid.parse::<i32>().ok())
        else {
            continue;
        };
        // SAFETY: kill with signal 0 only asks whether the process exists
        let alive = pid == std::process::id() as i32
            || unsafe { libc::kill(pid, 0) } == 0
            || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM);
        if !alive && std::fs::remove_file(e.path()).is_ok() {
            removed += 1;
        }
    }
    removed
}

/// Writes `bytes` to `path` atomically (temp file, fsync, rename, folder sync), creating
/// the folder if needed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let dir = folder(path);
    std::fs::create_dir_all(dir).map_err(err("creating", dir))?;
    let tmp = temp_beside(path);
    let written = create_temp(&tmp)
        .and_then(|mut f| {
            f.write_all(bytes)?;
            f.sync_all()
        })
        .map_err(err("writing", &tmp))
        .and_then(|()| rename(&tmp, path));
    finish(dir, &tmp, written)
}

fn folder(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

fn rename(tmp: &Path, path: &Path) -> Result<(), WriteError> {
    fault_point(path);
    std::fs::rename(tmp, path).map_err(err("renaming into place", path))
}

/// After the rename (or a failure): a failed write removes its temp file; a done one syncs
/// the folder, since the rename is durable once the folder's entry is (a folder that
/// cannot be opened for syncing, on some filesystems, still holds the whole file).
fn finish(dir: &Path, tmp: &Path, written: Result<(), WriteError>) -> Result<(), WriteError> {
    if written.is_err() {
        let _ = std::fs::remove_file(tmp);
        return written;
    }
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// As [`write_atomic`], for a writer that wants a path (a library that saves to a file):
/// `write` fills the temp file it is given; on its error the temp file is removed and the
/// target left as it was.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&Path) -> std::io::Result<()>,
) -> Result<(), WriteError> {
    let dir = folder(path);
    std::fs::create_dir_all(dir).map_err(err("creating", dir))?;
    let tmp = temp_beside(path);
    // the temp file exists, fresh and ours, before the writer opens it by name
    let written = create_temp(&tmp)
        .map(drop)
        .and_then(|()| write(&tmp))
        .map_err(err("writing", &tmp))
        .and_then(|()| {
            File::options()
                .write(true)
                .custom_flags(libc::O_NOFOLLOW)
                .open(&tmp)
                .and_then(|f| f.sync_all())
                .map_err(err("syncing", &tmp))
        })
        .and_then(|()| rename(&tmp, path));
    finish(dir, &tmp, written)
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
    fn a_symlink_at_the_temp_name_is_replaced_not_followed() {
        let dir = tempfile::tempdir().unwrap();
        let victim = dir.path().join("victim");
        std::fs::write(&victim, b"keep me").unwrap();
        let path = dir.path().join("out/summary.json");
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::os::unix::fs::symlink(&victim, temp_beside(&path)).unwrap();
        write_atomic(&path, b"report").unwrap();
        assert_eq!(std::fs::read(&victim).unwrap(), b"keep me");
        assert_eq!(std::fs::read(&path).unwrap(), b"report");
        // and for a writer that opens the temp file by name
        std::os::unix::fs::symlink(&victim, temp_beside(&path)).unwrap();
        write_atomic_with(&path, |tmp| std::fs::write(tmp, b"tensors")).unwrap();
        assert_eq!(std::fs::read(&victim).unwrap(), b"keep me");
        assert_eq!(std::fs::read(&path).unwrap(), b"tensors");
    }

    #[test]
    fn names_that_leave_their_folder_are_refused() {
        let out = Path::new("runs/eval");
        assert_eq!(
            inside(out, "frontier/room-s0").unwrap(),
            out.join("frontier/room-s0")
        );
        for (name, why) in [
            ("../../etc/passwd", "`..`"),
            ("a/../../b", "`..`"),
            ("/etc/passwd", "absolute"),
            ("", "empty"),
        ] {
            let e = inside(out, name).unwrap_err().to_string();
            assert!(e.contains(why) && e.contains("runs/eval"), "{name}: {e}");
        }
    }

    #[test]
    fn stale_temps_of_dead_processes_are_removed_and_live_ones_kept() {
        let dir = tempfile::tempdir().unwrap();
        // pid 2^22 + 1 is above Linux's pid_max limit, so no process has it
        let dead = dir.path().join(".summary.json.tmp-4194305");
        let mine = temp_beside(&dir.path().join("log.jsonl"));
        let other = dir.path().join("summary.json");
        for p in [&dead, &mine, &other] {
            std::fs::write(p, b"x").unwrap();
        }
        assert_eq!(remove_stale_temps(dir.path()), 1);
        assert!(!dead.exists() && mine.exists() && other.exists());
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
