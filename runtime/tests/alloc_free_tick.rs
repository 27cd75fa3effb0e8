//! No allocation per tick after warm-up.
//!
//! (a) Rust heap: the runtime's global allocator (the per-thread pool of
//! `vantage_runtime::alloc`, as in the `vantage` binary) over a counting system allocator,
//! counting only on the loop's thread and only inside `tick`, over 300 ticks of the real loop:
//! the embedded simulator in lock-step, every agent (frontier, learned, random, scripted),
//! every per-step reward (sift_keyframe, sift_matches, novelty, progress), the mapper
//! consumer on its own thread. Calls that
//! reach the system allocator must be 0; calls served from the pool (iceoryx2 boxes one state
//! per loan) are reported.
//!
//! (b) C heap: the same run re-executed with the malloc interposer preloaded reports OpenCV's
//! allocations per stage, as they are; with the native SIFT engine every stage must count 0.

mod common;

use iceoryx2::prelude::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use vantage_runtime::alloc::PoolAllocator;
use vantage_runtime::clock::{Clock, SimClock};
use vantage_runtime::config::{PolicyKind, RunConfig};
use vantage_runtime::keyframes::consumer::{MapperThread, PoseLog};
use vantage_runtime::onboard::OnboardLoop;
use vantage_runtime::reward::keyframe::{KeyframeConfig, SiftKeyframeScorer};
use vantage_runtime::reward::novelty::{NoveltyConfig, NoveltyScorer};
use vantage_runtime::reward::progress::ProgressScorer;
use vantage_runtime::reward::sift::SiftBackend;
use vantage_runtime::reward::sift_matches::SiftMatchesScorer;
use vantage_runtime::reward::surface::{SurfaceConfig, SurfaceScorer};
use vantage_runtime::reward::weighted::Weighted;
use vantage_runtime::tap::{tap, Received, TapConfig};
use vantage_sim_bridge::server::{BridgeConfig, BridgeServer};
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::{ClockDomain, ServiceNames};
use vantage_testkit::unique_prefix;

struct Counting<A: GlobalAlloc>(&'static AtomicU64, A);

/// Calls that reach the system allocator.
static RUST_ALLOCS: AtomicU64 = AtomicU64::new(0);
/// Calls made to the global allocator (pool hits included).
static POOL_CALLS: AtomicU64 = AtomicU64::new(0);
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn count(counter: &AtomicU64) {
    if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
        counter.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl<A: GlobalAlloc> GlobalAlloc for Counting<A> {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(self.0);
        self.1.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count(self.0);
        self.1.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count(self.0);
        self.1.realloc(ptr, layout, new_size)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        self.1.dealloc(ptr, layout)
    }
}

#[global_allocator]
static GLOBAL: Counting<PoolAllocator<Counting<System>>> = Counting(
    &POOL_CALLS,
    PoolAllocator::new(Counting(&RUST_ALLOCS, System)),
);

const WARM_UP: usize = 60;
const MEASURED: usize = 300;

#[test]
fn a_tick_allocates_nothing_on_the_rust_heap() {
    let mut config = RunConfig::default();
    config.policy.kind = PolicyKind::Frontier;
    measure(config.make_policy().unwrap(), "frontier", false);
}

/// With a viewer attached (`--rerun`): the tap copies each tick's record and image into its
/// preallocated slots inside the tick; a consumer on another thread (as the Rerun logger)
/// takes and recycles them. The tick still allocates nothing.
#[test]
fn a_tick_with_the_viewer_tap_allocates_nothing() {
    let mut config = RunConfig::default();
    config.policy.kind = PolicyKind::Frontier;
    measure(config.make_policy().unwrap(), "frontier, viewer tap", true);
}

/// The conformance half of this file: every agent, with every per-step scorer (the mix in
/// `measure`), allocates nothing per tick.
#[test]
fn a_tick_with_the_random_and_scripted_agents_allocates_nothing() {
    for kind in [PolicyKind::Random, PolicyKind::Scripted] {
        let mut config = RunConfig::default();
        config.policy.kind = kind;
        measure(config.make_policy().unwrap(), &format!("{kind:?}"), false);
    }
}

/// The trained network in the loop: observation encoding and the plain forward, sampling;
/// with each action set (the planner's grid and search, the seen channel's voxels and the
/// map channels' planes are allocated up front).
#[test]
fn a_tick_with_the_learned_policy_allocates_nothing() {
    use vantage_policy::ActionSet;
    for (actions, seen) in [
        (ActionSet::Motions, false),
        (ActionSet::PlannerOrTurn, true),
        (ActionSet::GoalSector, true),
    ] {
        let goal_sector = actions == ActionSet::GoalSector;
        let mut arch = vantage_policy::Arch {
            actions,
            decide_every: if goal_sector { 4 } else { 1 },
            ..vantage_policy::Arch::default()
        };
        arch.obs.seen = seen;
        arch.obs.map = goal_sector;
        let params = vantage_policy::init::initial_values(&arch, 1);
        let policy = vantage_runtime::agents::LearnedPolicy::new(
            arch,
            params,
            vantage_runtime::agents::learned::Choice::Sample,
            4,
        )
        .unwrap();
        measure(
            Box::new(policy),
            &format!("learned, {actions:?}, seen {seen}"),
            false,
        );
    }
}

/// The native SIFT engine in the reward stage: nothing on the Rust heap here, and nothing on
/// the C heap either (`with_the_native_engine_no_stage_allocates_on_the_c_heap`).
#[test]
fn a_native_sift_tick_allocates_nothing_on_the_rust_heap() {
    let mut config = RunConfig::default();
    config.policy.kind = PolicyKind::Frontier;
    measure_with(
        config.make_policy().unwrap(),
        "frontier, native SIFT",
        false,
        SiftBackend::Native,
    );
}

fn measure(policy: Box<dyn vantage_runtime::agents::Policy>, label: &str, viewer: bool) {
    measure_with(policy, label, viewer, SiftBackend::OpenCv)
}

fn measure_with(
    policy: Box<dyn vantage_runtime::agents::Policy>,
    label: &str,
    viewer: bool,
    engine: SiftBackend,
) {
    let names = ServiceNames::with_prefix(&unique_prefix("alloc"));
    let (w, h) = (128, 128);
    let sim = Simulator::new(&SceneSource::Procedural(7), SimConfig::sized(w, h), 2).unwrap();
    let mut server =
        BridgeServer::<local::Service>::new(sim, BridgeConfig::lock_step(names.clone())).unwrap();
    let mut config = RunConfig {
        width: w,
        height: h,
        ..RunConfig::default()
    };
    config.reward.sift.engine = engine;
    let mapper =
        MapperThread::spawn::<local::Service>(&names, 8, Box::new(PoseLog::default())).unwrap();
    // every per-step reward at once: sift_keyframe, sift_matches, novelty, progress and
    // surface, normalised
    let sift = config.reward.sift;
    let scorer = Weighted::new(
        vec![
            (
                1.0,
                Box::new(SiftKeyframeScorer::new(sift, KeyframeConfig::default()).unwrap()),
            ),
            (1.0, Box::new(SiftMatchesScorer::new(sift).unwrap())),
            (1.0, Box::new(NoveltyScorer::new(NoveltyConfig::default()))),
            (1.0, Box::new(ProgressScorer::default())),
            (1.0, Box::new(SurfaceScorer::new(SurfaceConfig::default()))),
        ],
        500,
    );
    let mut lp = OnboardLoop::<local::Service>::new(
        &names,
        policy,
        Box::new(scorer),
        config.loop_settings(),
    )
    .unwrap();
    lp.start_lock_step().unwrap();
    let mut clock = SimClock::default();
    server.publish_frame(0, ClockDomain::Virtual, 0).unwrap();
    // the viewer's tap and a consumer that keeps its slots flowing
    let (mut tap, consumer) = if viewer {
        let (tap, rx) = tap(TapConfig::for_frames(w, h));
        let consumer = std::thread::spawn(move || {
            let (mut images, mut maps) = (0u64, 0u64);
            loop {
                match rx.recv_timeout(std::time::Duration::from_millis(50)) {
                    Received::Record(r) => {
                        images += r.has_image as u64;
                        maps += r.has_map as u64;
                        rx.recycle(r);
                    }
                    Received::Nothing => {}
                    Received::Closed => return (images, maps, rx.counts.snapshot()),
                }
            }
        });
        (Some(tap), Some(consumer))
    } else {
        (None, None)
    };
    let (mut measured_allocs, mut pool_calls) = (0, 0);
    for i in 0..WARM_UP + MEASURED {
        if i == WARM_UP {
            lp.reset_stats();
        }
        let before = RUST_ALLOCS.load(Ordering::Relaxed);
        let calls_before = POOL_CALLS.load(Ordering::Relaxed);
        COUNTING.with(|c| c.set(true));
        let out = lp.tick(&clock, |frame, score| {
            if let Some(t) = tap.as_mut() {
                t.frame(frame, score);
            }
        });
        if let (Some(t), Ok(out)) = (tap.as_mut(), &out) {
            t.agent(&*lp.policy);
            t.tick(i as u64, out);
        }
        COUNTING.with(|c| c.set(false));
        out.unwrap();
        if viewer {
            // the consumer keeps up at the loop's pace (as the logger at 10 Hz)
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        if i >= WARM_UP {
            measured_allocs += RUST_ALLOCS.load(Ordering::Relaxed) - before;
            pool_calls += POOL_CALLS.load(Ordering::Relaxed) - calls_before;
        }
        server.step_lock_step(clock.now_ns()).unwrap();
        clock.advance(100_000_000);
    }
    let (stats, _) = mapper.finish().unwrap();
    drop(tap);
    if let Some(consumer) = consumer {
        let (images, maps, counts) = consumer.join().unwrap();
        assert_eq!(counts.records + counts.dropped, (WARM_UP + MEASURED) as u64);
        assert!(
            images > 0,
            "the consumer got the frames' images: {counts:?}"
        );
        assert!(maps > 0, "and the frontier agent's map every 10th tick");
        println!("viewer tap: {counts:?}");
    }
    let c = lp.counters;
    assert_eq!(c.frames, MEASURED as u64, "a frame every tick in lock-step");
    assert_eq!(c.scorer_errors, 0);
    assert!(c.keyframes > 0, "the scorer picked keyframes: {c:?}");
    assert!(stats.received > 0, "the mapper consumer got them");
    let report = serde_json::json!({
        "policy": label,
        "ticks": MEASURED,
        "rust_allocs": measured_allocs,
        "rust_allocs_served_by_pool": pool_calls,
        "c_allocs_per_stage": c.c_allocs,
        "c_allocs_process_total": c_total(),
        "keyframes": c.keyframes,
    });
    println!("allocation report: {report}");
    if let Ok(path) = std::env::var("VANTAGE_ALLOC_REPORT") {
        std::fs::write(path, report.to_string()).unwrap();
    }
    assert_eq!(
        measured_allocs, 0,
        "Rust heap allocations in {MEASURED} ticks after warm-up"
    );
}

/// The interposer's process-wide count, when preloaded.
fn c_total() -> Option<u64> {
    unsafe {
        let p = libc::dlsym(libc::RTLD_DEFAULT, c"vantage_malloc_count_total".as_ptr());
        (!p.is_null())
            .then(|| std::mem::transmute::<*mut libc::c_void, extern "C" fn() -> u64>(p)())
    }
}

/// Re-runs the test `exact` in a child with the interposer preloaded; its report.
fn under_interposer(exact: &str) -> serde_json::Value {
    let exe = std::env::current_exe().unwrap();
    let lib = vantage_runtime::alloc_probe::interposer_beside(&exe).unwrap_or_else(|| {
        panic!(
            "libvantage_malloc_count.so is missing beside {}: build it with `cargo build -p \
             vantage-malloc-count` (make test does)",
            exe.display()
        )
    });
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("alloc.json");
    let out = std::process::Command::new(&exe)
        .args(["--exact", exact, "--nocapture"])
        .env("LD_PRELOAD", &lib)
        .env("VANTAGE_ALLOC_REPORT", &report)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "child failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(json["rust_allocs"], 0);
    let total = json["c_allocs_process_total"].as_u64();
    assert!(
        total.is_some_and(|t| t > 0),
        "the interposer was loaded and counted: {json}"
    );
    json
}

/// C heap allocations per stage (capture, inference, reward, publish) over the measured ticks.
fn stages(json: &serde_json::Value) -> Vec<u64> {
    let stages: Vec<u64> = json["c_allocs_per_stage"]
        .as_array()
        .expect("the loop found the interposer")
        .iter()
        .map(|s| s.as_u64().unwrap())
        .collect();
    assert_eq!(stages.len(), 4);
    let per_tick: Vec<f64> = stages.iter().map(|&s| s as f64 / MEASURED as f64).collect();
    println!(
        "{}: C heap allocations per tick (capture, inference, reward, publish): {per_tick:?}",
        json["policy"]
    );
    stages
}

#[test]
fn opencv_heap_allocations_are_counted_per_stage_with_the_interposer() {
    if std::env::var_os("VANTAGE_ALLOC_REPORT").is_some() {
        return; // we are the child of this very test
    }
    let json = under_interposer("a_tick_allocates_nothing_on_the_rust_heap");
    let stages = stages(&json);
    // capture, inference and publish are ours and preallocated; reward is OpenCV's
    assert_eq!(stages[0], 0, "capture allocates on the C heap: {json}");
    assert_eq!(stages[1], 0, "inference allocates on the C heap: {json}");
    assert_eq!(stages[3], 0, "publish allocates on the C heap: {json}");
    assert!(
        stages[2] > 0,
        "OpenCV's SIFT allocates, and the interposer sees it: {json}"
    );
}

#[test]
fn with_the_native_engine_no_stage_allocates_on_the_c_heap() {
    if std::env::var_os("VANTAGE_ALLOC_REPORT").is_some() {
        return;
    }
    let json = under_interposer("a_native_sift_tick_allocates_nothing_on_the_rust_heap");
    assert_eq!(stages(&json), [0, 0, 0, 0], "{json}");
}
