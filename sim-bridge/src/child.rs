//! A simulator, bridge or peer in a child process, stopped when its guard drops: asked with
//! SIGTERM first (so it leaves its iceoryx2 services clean), killed if it has not exited
//! within the grace period, and always reaped — a failing test or an interrupted demo
//! leaves no process behind.

use std::process::Child;
use std::time::{Duration, Instant};

/// How long a child gets to exit after SIGTERM before SIGKILL.
pub const GRACE: Duration = Duration::from_secs(3);

/// Owns a child process; dropping it stops and reaps the child.
#[derive(Debug)]
pub struct ChildGuard(pub Child);

impl ChildGuard {
    /// SIGKILL now, without the grace period (a fault injected on purpose).
    pub fn kill_now(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }

    /// The child has exited (and is reaped).
    pub fn exited(&mut self) -> bool {
        matches!(self.0.try_wait(), Ok(Some(_)))
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if self.exited() {
            return;
        }
        // SAFETY: kill(2) with a pid this process spawned and has not yet reaped
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + GRACE;
        while Instant::now() < deadline {
            if self.exited() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.kill_now();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;

    #[test]
    fn a_dropped_guard_stops_and_reaps_its_child() {
        let child = Command::new("sleep").arg("30").spawn().unwrap();
        let pid = child.id() as i32;
        let t0 = Instant::now();
        drop(ChildGuard(child));
        assert!(t0.elapsed() < GRACE, "sleep exits on SIGTERM");
        // reaped: the pid no longer names a process of ours
        assert_eq!(unsafe { libc::kill(pid, 0) }, -1);
    }

    #[test]
    fn a_child_that_ignores_sigterm_is_killed_after_the_grace_period() {
        let child = Command::new("sh")
            .args(["-c", "trap '' TERM; sleep 30"])
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(200)); // let the trap be set
        let pid = child.id() as i32;
        let t0 = Instant::now();
        drop(ChildGuard(child));
        assert!(t0.elapsed() >= GRACE);
        assert_eq!(unsafe { libc::kill(pid, 0) }, -1);
    }
}
