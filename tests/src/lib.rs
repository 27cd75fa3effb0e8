//! Shared helpers for vantage's end-to-end tests.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};

/// A service prefix unique to this process and call, so tests never share iceoryx2 resources.
pub fn unique_prefix(test: &str) -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("vantage-test/{test}/{}-{n}-{nanos}", std::process::id())
}

/// Deterministic test pattern for colour byte `i` of frame `sequence`.
pub fn pattern_rgb(i: usize, sequence: u64) -> u8 {
    ((i as u64 * 31 + sequence) % 251) as u8
}

/// Deterministic test pattern for depth sample `i` (millimetres).
pub fn pattern_depth(i: usize) -> u16 {
    ((i * 7) % 65_000) as u16
}

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The venv's Python (with iceoryx2==0.10.0), which `scripts/install-deps` makes.
pub fn python() -> PathBuf {
    let p = root().join(".venv/bin/python");
    assert!(
        p.exists(),
        "{} is missing: run scripts/install-deps (it makes the venv with iceoryx2==0.10.0)",
        p.display()
    );
    p
}

/// An `XDG_RUNTIME_DIR` for child processes (silences Mesa).
pub fn xdg() -> PathBuf {
    let dir = std::env::temp_dir().join("vantage-xdg");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A child process killed (and reaped) when dropped, so a failing test leaves none behind.
pub struct Kill(pub Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts the Python bridge (`python -m vantage_bridge`) with the stand-in simulator on
/// `prefix`, with extra arguments.
pub fn spawn_python_bridge(prefix: &str, args: &[&str]) -> Kill {
    let child = Command::new(python())
        .args([
            "-m",
            "vantage_bridge",
            "--sim",
            "standin",
            "--prefix",
            prefix,
        ])
        .args(args)
        .env("PYTHONPATH", root().join("sim-bridge/python"))
        .env("XDG_RUNTIME_DIR", xdg())
        .stdout(Stdio::null())
        .spawn()
        .expect("starting the Python bridge");
    Kill(child)
}
