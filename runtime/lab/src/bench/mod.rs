//! `vantage bench`: system-level benchmarks that print a table and write JSON. Times are
//! measured here and reported; tests only check that the benchmarks run.

pub mod loop_rates;
pub mod mapper;
pub mod mapper_quality;
pub mod memory;
pub mod sift;
pub mod sim;
pub mod soak;
pub mod transport;

pub use vantage_recon_bench::{machine, parse_row, Timing};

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
