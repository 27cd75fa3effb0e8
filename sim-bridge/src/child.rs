//! A simulator, bridge or peer in a child process, stopped when its guard drops: asked with
//! SIGTERM first (so it leaves its iceoryx2 services clean), killed if it has not exited
//! within the grace period, and always reaped — a failing test or an interrupted demo
//! leaves no process behind.

use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

/// How long a child gets to exit after SIGTERM before SIGKILL.
pub const GRACE: Duration = Duration::from_secs(3);

/// Owns a child process; dropping it stops and reaps the child.
#[derive(Debug)]
pub struct ChildGuard(pub Child);

impl ChildGuard {
    /// SIGKILL now, without the grace period (a fault injected on purpose).
    pub fn kill_now(&mut self) -> Option<ExitStatus> {
        let _ = self.0.kill();
        self.0.wait().ok()
    }

    /// The child's exit status once it has exited (and is reaped).
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.0.try_wait().ok().flatten()
    }

    /// Stops the child as dropping the guard does — SIGTERM, up to [`GRACE`] to exit, then
    /// SIGKILL — and returns how it ended.
    pub fn stop(&mut self) -> Option<ExitStatus> {
        if let Some(status) = self.exited() {
            return Some(status);
        }
        // SAFETY: kill(2) with a pid this process spawned and has not yet reaped
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + GRACE;
        while Instant::now() < deadline {
            if let Some(status) = self.exited() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.kill_now()
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::BufRead;
    use std::os::unix::process::ExitStatusExt;
    use std::process::{Command, Stdio};

    #[test]
    fn a_stopped_child_ends_on_sigterm_and_is_reaped() {
        let mut guard = ChildGuard(Command::new("sleep").arg("30").spawn().unwrap());
        let pid = guard.0.id() as i32;
        let status = guard.stop().expect("reaped");
        assert_eq!(status.signal(), Some(libc::SIGTERM), "asked, not killed");
        // reaped: the pid no longer names a process of ours
        assert_eq!(unsafe { libc::kill(pid, 0) }, -1);
        drop(guard); // a second stop is harmless
    }

    #[test]
    fn a_child_that_ignores_sigterm_is_killed_after_the_grace_period() {
        // the shell ignores SIGTERM, says so, and becomes `sleep` (which keeps ignoring it)
        let child = Command::new("sh")
            .args(["-c", "trap '' TERM; echo ready; exec sleep 30"])
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let mut guard = ChildGuard(child);
        let mut line = String::new();
        std::io::BufReader::new(guard.0.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        assert_eq!(line.trim(), "ready");
        let pid = guard.0.id() as i32;
        let status = guard.stop().expect("reaped");
        assert_eq!(
            status.signal(),
            Some(libc::SIGKILL),
            "killed after the grace"
        );
        assert_eq!(unsafe { libc::kill(pid, 0) }, -1);
    }
}
