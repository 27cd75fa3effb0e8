//! Simulator and loop as separate processes over `ipc`: `vantage sim` in lock-step in a
//! child process, the onboard loop here. The child is killed mid-run (SIGKILL, no clean-up):
//! the loop counts stale ticks, publishes `stop`, and picks up a freshly started source.

#[path = "../../tests/common/mod.rs"]
mod common;

use iceoryx2::prelude::*;
use std::process::{Child, Command};
use std::time::{Duration, Instant};
use vantage_runtime::agents::RandomPolicy;
use vantage_runtime::clock::RealClock;
use vantage_runtime::onboard::{LoopSettings, OnboardLoop};
use vantage_runtime::reward::keyframe::{KeyframeConfig, SiftKeyframeScorer};
use vantage_runtime::reward::sift::SiftConfig;
use vantage_sim_bridge::node::subscriber;
use vantage_sim_bridge::wire::*;
use vantage_testkit::unique_prefix;
use vantage_testkit::ChildGuard;

fn start_sim(prefix: &str, seed: u64) -> Child {
    Command::new(env!("CARGO_BIN_EXE_vantage"))
        .args(["sim", "--mode", "lock-step", "--prefix", prefix])
        .args(["--width", "64", "--height", "64", "--scene", "procedural:7"])
        .args(["--seed", &seed.to_string()])
        .env("RUST_LOG", "warn")
        .spawn()
        .expect("spawning vantage sim")
}

fn tick_until(
    lp: &mut OnboardLoop<ipc::Service>,
    clock: &RealClock,
    what: &str,
    mut done: impl FnMut(&OnboardLoop<ipc::Service>) -> bool,
) {
    let deadline = Instant::now() + Duration::from_secs(90);
    while !done(lp) {
        assert!(
            Instant::now() < deadline,
            "timed out waiting for {what}: {:?}",
            lp.counters
        );
        lp.tick(clock, |_, _| {}).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn sim_and_loop_in_two_processes_survive_a_killed_source() {
    let prefix = unique_prefix("twoproc");
    let names = ServiceNames::with_prefix(&prefix);
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let actions = subscriber(&open_action_service(&node, &names.actions).unwrap()).unwrap();
    let mut lp = OnboardLoop::<ipc::Service>::new(
        &names,
        Box::new(RandomPolicy::new(3)),
        Box::new(
            SiftKeyframeScorer::new(SiftConfig::default(), KeyframeConfig::default()).unwrap(),
        ),
        LoopSettings {
            expect_size: Some((64, 64)),
            source_timeout_ns: 500_000_000,
            ..LoopSettings::default()
        },
    )
    .unwrap();
    lp.start_lock_step().unwrap();
    let clock = RealClock::new();

    let mut first = ChildGuard(start_sim(&prefix, 1));
    tick_until(&mut lp, &clock, "30 frames from the first source", |lp| {
        lp.counters.frames >= 30
    });
    assert_eq!(lp.counters.rejected_frames, 0);
    assert!(lp.counters.actions >= 29, "lock-step: an action per frame");

    unsafe { libc::kill(first.0.id() as i32, libc::SIGKILL) };
    first.0.wait().unwrap();
    let frames_before = lp.counters.frames;
    tick_until(&mut lp, &clock, "the loss of the source", |lp| {
        lp.counters.source_losses == 1
    });
    assert!(lp.counters.stale_ticks > 0);
    let mut stops = 0;
    while let Some(a) = actions.receive().unwrap() {
        stops += (a.payload().decode().unwrap() == Primitive::Stop) as u32;
    }
    assert_eq!(stops, 1, "stop published once when the source went silent");

    let _second = ChildGuard(start_sim(&prefix, 2));
    tick_until(&mut lp, &clock, "frames from the restarted source", |lp| {
        lp.counters.frames >= frames_before + 20
    });
    assert_eq!(lp.counters.source_losses, 1);
    assert_eq!(
        lp.counters.rejections.backwards, 0,
        "a restarted source is a new stream"
    );
    assert_eq!(lp.counters.rejected_frames, 0);
}
