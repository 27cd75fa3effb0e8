//! Generated-input testing of every decoder (cargo-fuzz needs a nightly toolchain; this runs
//! on stable with `proptest`). [`run`] drives one target: a seeded number of cases
//! (`VANTAGE_FUZZ_CASES`, default 10⁴), a watchdog that aborts the process when one case runs
//! past its limit (a hang), a cap on the bytes one case may hold live on the calling thread
//! (measured by [`PeakAlloc`], which the test binary installs as its global allocator), and a
//! JSON line per target in `VANTAGE_FUZZ_REPORT` for `scripts/fuzz`'s table.

use proptest::strategy::Strategy;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestError, TestRng, TestRunner};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

thread_local! {
    // const-initialised, no destructor: usable inside the allocator
    static LIVE: Cell<i64> = const { Cell::new(0) };
    static PEAK: Cell<i64> = const { Cell::new(0) };
}
static INSTALLED: AtomicBool = AtomicBool::new(false);

fn track(delta: i64) {
    let _ = LIVE.try_with(|l| {
        let now = l.get() + delta;
        l.set(now);
        let _ = PEAK.try_with(|p| p.set(p.get().max(now)));
    });
}

/// The system allocator, counting the bytes each thread holds and their peak. Install it in
/// a fuzz test binary: `#[global_allocator] static A: PeakAlloc = PeakAlloc;`.
pub struct PeakAlloc;

unsafe impl GlobalAlloc for PeakAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        INSTALLED.store(true, Ordering::Relaxed);
        track(layout.size() as i64);
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        track(layout.size() as i64);
        System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        track(new_size as i64 - layout.size() as i64);
        System.realloc(ptr, layout, new_size)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        track(-(layout.size() as i64));
        System.dealloc(ptr, layout)
    }
}

/// Bytes the calling thread held at its peak while `f` ran, above what it held before.
pub fn peak_during<T>(f: impl FnOnce() -> T) -> (T, u64) {
    let start = LIVE.with(|l| l.get());
    PEAK.with(|p| p.set(start));
    let out = f();
    let peak = PEAK.with(|p| p.get());
    (out, (peak - start).max(0) as u64)
}

/// What one target may spend on one case.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// A case running longer is a hang: the watchdog aborts the process, naming the target.
    pub per_case: Duration,
    /// Live bytes one case may add on its thread.
    pub alloc_bytes: u64,
}

impl Limits {
    /// Generous for inputs of a few KiB: 5 s and 16 MiB.
    pub const SMALL_INPUT: Limits = Limits {
        per_case: Duration::from_secs(5),
        alloc_bytes: 16 << 20,
    };
}

/// The number of cases each target runs: `VANTAGE_FUZZ_CASES`, else 10⁴.
pub fn cases() -> u32 {
    std::env::var("VANTAGE_FUZZ_CASES")
        .ok()
        .and_then(|v| v.replace('_', "").parse().ok())
        .unwrap_or(10_000)
}

/// What one target's run found, as `scripts/fuzz` tabulates it.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub target: String,
    pub cases: u32,
    pub seconds: f64,
    pub failures: u32,
    pub slowest_case_ms: f64,
    pub peak_alloc_bytes: u64,
}

/// Runs `property` on `cases()` inputs from `strategy` (seeded from the target's name, or
/// `VANTAGE_FUZZ_SEED`). The property fails by returning an error or panicking; the first
/// failure is shrunk to a minimal input and this function panics with it, after writing the
/// report line. Reports go to `VANTAGE_FUZZ_REPORT` (appended) when it is set.
pub fn run<S>(
    target: &str,
    limits: Limits,
    strategy: S,
    property: impl Fn(S::Value) -> Result<(), TestCaseError>,
) -> Outcome
where
    S: Strategy,
    S::Value: std::fmt::Debug,
{
    drop(std::hint::black_box(Box::new(0u64)));
    assert!(
        INSTALLED.load(Ordering::Relaxed),
        "fuzz target {target}: install vantage_testkit::fuzz::PeakAlloc as the test binary's global allocator"
    );
    let cases = cases();
    let seed = std::env::var("VANTAGE_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse::<u64>().ok())
        .unwrap_or(0);
    let mut key = [0u8; 32];
    let name_hash = fnv1a64(target.as_bytes()) ^ seed;
    key[..8].copy_from_slice(&name_hash.to_le_bytes());
    key[8..16].copy_from_slice(&seed.to_le_bytes());
    let config = Config {
        cases,
        failure_persistence: None,
        max_shrink_iters: 2048,
        ..Config::default()
    };
    let mut runner =
        TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &key));

    // the watchdog: the start of the running case, in ms since `t0` (0: between cases)
    let t0 = Instant::now();
    let started = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let watchdog = {
        let (started, done, name) = (started.clone(), done.clone(), target.to_string());
        std::thread::spawn(move || {
            while !done.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(50));
                let s = started.load(Ordering::Relaxed);
                let now = t0.elapsed().as_millis() as u64 + 1;
                if s != 0 && now.saturating_sub(s) > limits.per_case.as_millis() as u64 {
                    eprintln!(
                        "fuzz target {name}: one case ran for more than {:?} (a hang); aborting",
                        limits.per_case
                    );
                    std::process::abort();
                }
            }
        })
    };

    let slowest = Cell::new(0f64);
    let peak_alloc = Cell::new(0u64);
    let result = runner.run(&strategy, |value| {
        started.store(t0.elapsed().as_millis() as u64 + 1, Ordering::Relaxed);
        let began = Instant::now();
        let (outcome, peak) = peak_during(|| property(value));
        started.store(0, Ordering::Relaxed);
        slowest.set(slowest.get().max(began.elapsed().as_secs_f64() * 1e3));
        peak_alloc.set(peak_alloc.get().max(peak));
        outcome?;
        if peak > limits.alloc_bytes {
            return Err(TestCaseError::fail(format!(
                "one case held {peak} bytes, over the cap of {}",
                limits.alloc_bytes
            )));
        }
        Ok(())
    });
    done.store(true, Ordering::Relaxed);
    let _ = watchdog.join();

    let outcome = Outcome {
        target: target.to_string(),
        cases,
        seconds: t0.elapsed().as_secs_f64(),
        failures: u32::from(result.is_err()),
        slowest_case_ms: slowest.get(),
        peak_alloc_bytes: peak_alloc.get(),
    };
    report(&outcome);
    match result {
        Ok(()) => outcome,
        Err(TestError::Fail(why, input)) => {
            panic!("fuzz target {target} failed: {why}\nminimal input: {input:#?}")
        }
        Err(TestError::Abort(why)) => panic!("fuzz target {target} aborted: {why}"),
    }
}

fn report(o: &Outcome) {
    let Some(path) = std::env::var_os("VANTAGE_FUZZ_REPORT") else {
        return;
    };
    let line = format!(
        "{{\"target\":\"{}\",\"cases\":{},\"seconds\":{:.3},\"failures\":{},\"slowest_case_ms\":{:.3},\"peak_alloc_bytes\":{}}}\n",
        o.target, o.cases, o.seconds, o.failures, o.slowest_case_ms, o.peak_alloc_bytes
    );
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .expect("opening VANTAGE_FUZZ_REPORT");
    f.write_all(line.as_bytes())
        .expect("appending to VANTAGE_FUZZ_REPORT");
}

fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ *b as u64).wrapping_mul(0x100_0000_01b3)
    })
}
