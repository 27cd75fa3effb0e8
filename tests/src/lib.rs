//! Shared helpers for vantage's end-to-end tests.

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
