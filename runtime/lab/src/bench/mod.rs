//! `vantage bench`: system-level benchmarks that print a table and write JSON. Times are
//! measured here and reported; tests only check that the benchmarks run.

pub mod loop_rates;
pub mod mapper;
pub mod mapper_quality;
pub mod memory;
pub mod sift;
pub mod sim;
pub mod transport;

use serde::Serialize;

/// Summary of repeated timings, milliseconds.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Timing {
    pub runs: usize,
    pub mean_ms: f64,
    pub p50_ms: f64,
    pub min_ms: f64,
    pub max_ms: f64,
}

impl Timing {
    pub fn of(mut samples_ms: Vec<f64>) -> Timing {
        samples_ms.sort_by(|a, b| a.total_cmp(b));
        let n = samples_ms.len().max(1);
        Timing {
            runs: samples_ms.len(),
            mean_ms: samples_ms.iter().sum::<f64>() / n as f64,
            p50_ms: samples_ms.get(samples_ms.len() / 2).copied().unwrap_or(0.0),
            min_ms: samples_ms.first().copied().unwrap_or(0.0),
            max_ms: samples_ms.last().copied().unwrap_or(0.0),
        }
    }
}

/// CPU model and core count, for the record.
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!("{cpu}, {cores} cores")
}

/// Re-runs this command with the malloc-counting interposer (`libvantage_malloc_count.so`,
/// built next to the binary by `cargo build --release --workspace`) preloaded, so the loop
/// can report C heap allocations per tick. Returns without re-running when it is already
/// loaded, when `VANTAGE_NO_PRELOAD` is set, or when the library is not found (said once).
pub fn preload_malloc_count() -> anyhow::Result<()> {
    use std::os::unix::process::CommandExt;
    if vantage_runtime::alloc_probe::c_heap_counter().is_some()
        || std::env::var_os("VANTAGE_NO_PRELOAD").is_some()
    {
        return Ok(());
    }
    let exe = std::env::current_exe()?;
    let Some(lib) = vantage_runtime::alloc_probe::interposer_beside(&exe) else {
        eprintln!(
            "note: libvantage_malloc_count.so not found beside {}; C heap allocations per tick \
             are not counted (build it: cargo build --release -p vantage-malloc-count)",
            exe.display()
        );
        return Ok(());
    };
    // exec only returns on failure; the marker stops a second attempt if the preload fails
    let err = std::process::Command::new(&exe)
        .args(std::env::args_os().skip(1))
        .env("LD_PRELOAD", &lib)
        .env("VANTAGE_NO_PRELOAD", "1")
        .exec();
    Err(anyhow::anyhow!(
        "re-running {} with {} preloaded: {err}",
        exe.display(),
        lib.display()
    ))
}
