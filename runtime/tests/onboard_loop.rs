//! The onboard loop in one process (`local::Service`, virtual clock): reward credit through
//! `answers_action`, telemetry, bad input at the boundary, a camera source that is absent,
//! lost and back, and a mapper that never reads.

mod common;

use common::*;
use iceoryx2::prelude::*;
use std::sync::atomic::AtomicBool;
use vantage_runtime::agents::RandomPolicy;
use vantage_runtime::clock::{Clock, FixedRate, SimClock};
use vantage_runtime::keyframes::consumer::{KeyframeConsumer, MapperThread, PoseLog};
use vantage_runtime::onboard::{Lifecycle, LoopError, LoopSettings, OnboardLoop, Rejections};
use vantage_sim_bridge::node::subscriber;
use vantage_sim_bridge::server::{BridgeConfig, BridgeServer};
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::*;
use vantage_testkit::unique_prefix;

const PERIOD_NS: u64 = 100_000_000;

/// Procedural room 7 at `size`² behind a lock-step bridge, and a loop running `policy` with
/// the [`Moved`] scorer, over `local` services named for `test`.
fn room_7(
    test: &str,
    size: u32,
    policy: Sequence,
    settings: LoopSettings,
) -> (
    ServiceNames,
    BridgeServer<local::Service>,
    OnboardLoop<local::Service>,
) {
    let names = ServiceNames::with_prefix(&unique_prefix(test));
    let config = SimConfig::sized(size, size);
    let sim = Simulator::new(&SceneSource::Procedural(7), config, 3).unwrap();
    let server =
        BridgeServer::<local::Service>::new(sim, BridgeConfig::lock_step(names.clone())).unwrap();
    let mut lp = OnboardLoop::<local::Service>::new(
        &names,
        Box::new(policy),
        Box::new(Moved::default()),
        settings,
    )
    .unwrap();
    lp.start_lock_step().unwrap();
    (names, server, lp)
}

#[test]
fn reward_is_credited_to_the_action_that_produced_the_frame() {
    use Primitive::*;
    let policy = Sequence(
        vec![MoveForward, TurnLeft, MoveForward, TurnRight, TurnLeft],
        0,
    );
    let (names, mut server, mut lp) = room_7("credit", 64, policy, LoopSettings::default());
    let node = NodeBuilder::new().create::<local::Service>().unwrap();
    let telemetry = subscriber(&open_telemetry_service(&node, &names.telemetry).unwrap()).unwrap();

    let mut clock = SimClock::default();
    server.publish_frame(0, ClockDomain::Virtual, 0).unwrap();
    let (mut forward_rewarded, mut turns, mut differs, mut telemetry_seen) = (0, 0, 0, 0);
    for _ in 0..40 {
        let out = lp.tick(&clock, |_, _| {}).unwrap();
        let score = out.score.expect("every tick has a frame in lock-step");
        if let Some(credit) = out.credit {
            if score.reward == 1.0 {
                assert_eq!(
                    credit.primitive, MoveForward,
                    "only moving earns the reward"
                );
                forward_rewarded += 1;
            }
            if credit.primitive != MoveForward {
                assert_eq!(score.reward, 0.0, "a turn never moves the camera");
                turns += 1;
            }
            differs += (Some(credit.primitive) != out.action) as u32;
        } else {
            assert_eq!(out.frame, Some(1), "only the first frame answers no action");
        }
        while let Some(t) = telemetry.receive().unwrap() {
            let t = *t.payload();
            assert_eq!(t.tick, lp.counters.ticks);
            assert_eq!(t.reward, score.reward);
            assert_eq!(
                t.rewarded_action,
                out.credit.map_or(0, |c| c.action_sequence)
            );
            assert_ne!(t.flags & telemetry_flags::FRAME, 0);
            telemetry_seen += 1;
        }
        server.step_lock_step(clock.now_ns()).unwrap();
        clock.advance(PERIOD_NS);
    }
    assert!(
        forward_rewarded >= 10,
        "forward steps rewarded: {forward_rewarded}"
    );
    assert!(turns >= 20, "turns credited: {turns}");
    // crediting the action decided at the same tick would be wrong on most ticks
    assert!(
        differs >= 30,
        "credit differs from this tick's decision on {differs} ticks"
    );
    assert_eq!(telemetry_seen, 40);
}

/// A started lock-step loop that expects 32×32 frames, and a camera of that size.
fn sized_32(
    test: &str,
) -> (
    ServiceNames,
    FakeCamera<local::Service>,
    OnboardLoop<local::Service>,
) {
    let names = ServiceNames::with_prefix(&unique_prefix(test));
    let cam = FakeCamera::<local::Service>::new(&names, 32, 32);
    let mut lp = random_loop(
        &names,
        LoopSettings {
            expect_size: Some((32, 32)),
            ..LoopSettings::default()
        },
    );
    lp.start_lock_step().unwrap();
    (names, cam, lp)
}

#[test]
fn bad_frames_are_rejected_and_counted_without_a_panic() {
    let (names, mut cam, mut lp) = sized_32("bad");
    let clock = SimClock::default();
    let tick = |lp: &mut OnboardLoop<local::Service>| lp.tick(&clock, |_, _| {}).unwrap();

    cam.publish(cam.header(100, 0.0));
    assert_eq!(tick(&mut lp).frame, Some(1));

    let mut small = FakeCamera::<local::Service>::new(&names, 16, 16);
    small.sequence = cam.sequence;
    small.publish(small.header(110, 0.0)); // wrong size for this loop
    cam.sequence = small.sequence;
    assert!(tick(&mut lp).frame.is_none());

    let mut h = cam.header(120, 0.0);
    h.pixel_format = 99;
    cam.publish(h);
    assert!(tick(&mut lp).frame.is_none());

    let mut h = cam.header(130, 0.0);
    h.world_from_camera.translation_m[1] = f32::NAN;
    cam.publish(h);
    assert!(tick(&mut lp).frame.is_none());

    let mut h = cam.header(140, 0.0);
    h.world_from_camera.rotation_xyzw = [0.0, 0.0, 0.0, 2.0];
    cam.publish(h);
    assert!(tick(&mut lp).frame.is_none());

    let h = cam.header(150, 0.0);
    cam.publish_with_len(h, 100); // payload shorter than the header claims
    assert!(tick(&mut lp).frame.is_none());

    let mut h = cam.header(160, 0.0);
    h.protocol_version = 7;
    cam.publish(h);
    assert!(tick(&mut lp).frame.is_none());

    cam.publish(cam.header(50, 0.0)); // timestamp before frame 1's
    assert!(tick(&mut lp).frame.is_none());

    cam.publish(cam.header(900, 0.0));
    let out = tick(&mut lp);
    assert_eq!(out.frame, Some(9));
    assert_eq!(lp.counters.frames, 2);
    assert_eq!(lp.counters.rejected_frames, 7);
    assert_eq!(
        lp.counters.rejections,
        Rejections {
            version: 1,
            unknown_field: 1,
            pose: 2,
            intrinsics: 0,
            payload: 1,
            size: 1,
            backwards: 1,
        }
    );
    assert_eq!(lp.counters.ticks, 9);
    assert_eq!(lp.counters.keyframes, 2, "rejected frames are never scored");
}

/// Bad frames queued in front of a good one (a second publisher, a glitching driver) are
/// each counted by reason, and the good one is still used; a bad frame behind a good one
/// (older than it) too.
#[test]
fn every_queued_frame_is_checked_not_only_the_newest() {
    let (_, mut cam, mut lp) = sized_32("queued");
    let clock = SimClock::default();
    cam.publish(cam.header(100, 0.0));
    assert_eq!(lp.tick(&clock, |_, _| {}).unwrap().frame, Some(1));

    let mut h = cam.header(110, 0.0);
    h.protocol_version = 9;
    cam.publish(h);
    let mut h = cam.header(120, 0.0);
    h.world_from_camera.rotation_xyzw = [0.0, 0.0, 0.0, 3.0];
    cam.publish(h);
    cam.publish(cam.header(130, 0.0)); // good: frame 4
    cam.publish(cam.header(125, 0.0)); // older than the good one queued before it
    let out = lp.tick(&clock, |_, _| {}).unwrap();
    assert_eq!(out.frame, Some(4));
    assert_eq!(lp.counters.rejected_frames, 3);
    assert_eq!(lp.counters.rejections.version, 1);
    assert_eq!(lp.counters.rejections.pose, 1);
    assert_eq!(lp.counters.rejections.backwards, 1);
    assert_eq!(lp.counters.rejections.total(), 3);

    // two good frames: the newest is used, the other skipped unread
    cam.publish(cam.header(140, 0.0));
    cam.publish(cam.header(150, 0.0));
    assert_eq!(lp.tick(&clock, |_, _| {}).unwrap().frame, Some(7));
    assert_eq!(lp.counters.skipped_frames, 1);
    assert_eq!(lp.counters.rejected_frames, 3);
}

#[test]
fn an_absent_source_is_a_clear_error_naming_the_service() {
    let names = ServiceNames::with_prefix(&unique_prefix("absent"));
    let lp = random_loop(&names, LoopSettings::default());
    assert!(!lp.source_present());
    let mut clock = SimClock::default();
    let err = lp
        .wait_for_source(&mut clock, Some(2_000_000_000), &AtomicBool::new(false))
        .unwrap_err();
    assert!(matches!(err, LoopError::SourceAbsent { .. }));
    let msg = err.to_string();
    assert!(msg.contains(&names.frames), "{msg}");
    assert!(msg.contains("vantage sim"), "{msg}");
    assert!(
        clock.now_ns() >= 2_000_000_000,
        "it waited on the injected clock"
    );

    let _cam = FakeCamera::<local::Service>::new(&names, 32, 32);
    assert!(lp.source_present());
    lp.wait_for_source(&mut clock, Some(1), &AtomicBool::new(false))
        .unwrap();
}

/// A new (not started) loop on `names` with a seeded random policy and a scorer that keys
/// every frame.
fn random_loop(names: &ServiceNames, settings: LoopSettings) -> OnboardLoop<local::Service> {
    OnboardLoop::<local::Service>::new(
        names,
        Box::new(RandomPolicy::new(1)),
        Box::new(EveryFrame),
        settings,
    )
    .unwrap()
}

/// Drains `actions`: the last action sent is `Stop`, and it was sent once.
fn assert_one_stop_last(actions: &ActionSub) {
    let mut primitives = Vec::new();
    while let Some(a) = actions.receive().unwrap() {
        primitives.push(a.payload().decode().unwrap());
    }
    assert_eq!(primitives.last(), Some(&Primitive::Stop), "{primitives:?}");
    let stops = primitives.iter().filter(|p| **p == Primitive::Stop).count();
    assert_eq!(stops, 1, "{primitives:?}");
}

type ActionSub = iceoryx2::port::subscriber::Subscriber<local::Service, Action, ()>;

/// A new (not started) loop with a random policy and a scorer that keys every frame, and a
/// subscriber to the actions it sends (its node returned to keep it alive).
fn watched_loop(
    test: &str,
) -> (
    ServiceNames,
    Node<local::Service>,
    ActionSub,
    OnboardLoop<local::Service>,
) {
    let names = ServiceNames::with_prefix(&unique_prefix(test));
    let node = NodeBuilder::new().create::<local::Service>().unwrap();
    let actions = subscriber(&open_action_service(&node, &names.actions).unwrap()).unwrap();
    let lp = random_loop(&names, LoopSettings::default());
    (names, node, actions, lp)
}

#[test]
fn a_lost_source_keeps_the_rate_publishes_stop_and_is_picked_up_again() {
    let (names, _node, actions, mut lp) = watched_loop("lost");
    lp.start_lock_step().unwrap();
    let mut clock = SimClock::default();
    let mut rate = FixedRate::new(PERIOD_NS, 0);
    let mut cam = FakeCamera::<local::Service>::new(&names, 32, 32);
    for _ in 0..10 {
        cam.publish(cam.header(clock.now_ns(), 0.0));
        lp.run_tick(&mut clock, &mut rate, |_, _| {}).unwrap();
    }
    assert_eq!(lp.counters.frames, 10);
    drop(cam); // the camera process dies

    for _ in 0..20 {
        lp.run_tick(&mut clock, &mut rate, |_, _| {}).unwrap();
    }
    assert_eq!(lp.counters.stale_ticks, 20);
    assert_eq!(
        lp.counters.source_losses, 1,
        "lost once, stop published once"
    );
    assert_one_stop_last(&actions);

    // a restarted source: sequence from 1 and its own clock from 0 again
    let mut cam = FakeCamera::<local::Service>::new(&names, 32, 32);
    for i in 0..10 {
        cam.publish(cam.header(i * PERIOD_NS, 0.0));
        lp.run_tick(&mut clock, &mut rate, |_, _| {}).unwrap();
    }
    assert_eq!(
        lp.counters.frames, 20,
        "frames of the new source are accepted"
    );
    assert_eq!(lp.counters.rejections.backwards, 0);
    assert_eq!(lp.counters.deadline_misses, 0);
    assert_eq!(
        clock.now_ns(),
        40 * PERIOD_NS,
        "one tick per period throughout"
    );
    // after the loss it decides again on the new source's frames
    let mut after = 0;
    while let Some(a) = actions.receive().unwrap() {
        after += (a.payload().decode().unwrap() != Primitive::Stop) as u32;
    }
    assert!(after >= 1);
}

/// A started lock-step loop (random policy, every frame a keyframe) and a 32² camera for it.
fn every_frame_a_keyframe(
    names: &ServiceNames,
) -> (OnboardLoop<local::Service>, FakeCamera<local::Service>) {
    let mut lp = random_loop(names, LoopSettings::default());
    lp.start_lock_step().unwrap();
    (lp, FakeCamera::<local::Service>::new(names, 32, 32))
}

#[test]
fn a_mapper_that_never_reads_loses_only_the_oldest_keyframes() {
    let names = ServiceNames::with_prefix(&unique_prefix("slowmapper"));
    const BUFFER: usize = 8;
    let mut consumer = KeyframeConsumer::<local::Service>::new(&names, BUFFER).unwrap();
    let (mut lp, mut cam) = every_frame_a_keyframe(&names);
    let mut clock = SimClock::default();
    let mut rate = FixedRate::new(PERIOD_NS, 0);
    let mut published = 0;
    for i in 0..1000 {
        cam.publish(cam.header(clock.now_ns(), i as f32 * 0.01));
        let out = lp.run_tick(&mut clock, &mut rate, |_, _| {}).unwrap();
        published += out.keyframe_index.is_some() as u64;
    }
    assert_eq!(published, 1000, "every keyframe publish succeeded");
    assert_eq!(lp.counters.keyframes, 1000);
    assert_eq!(lp.counters.keyframe_publish_failures, 0);
    let mut log = PoseLog::default();
    assert_eq!(consumer.drain(&mut log).unwrap(), BUFFER);
    assert_eq!(consumer.stats.dropped, 1000 - BUFFER as u64);
    assert_eq!(consumer.stats.received, BUFFER as u64);
    let indices: Vec<u64> = log.poses.iter().map(|(i, _)| *i).collect();
    assert_eq!(
        indices,
        (993..=1000).collect::<Vec<_>>(),
        "the newest survive"
    );
    // the pose travels with the keyframe
    let x = log.poses.last().unwrap().1.translation_m[0];
    assert!((x - 9.99).abs() < 1e-4, "{x}");
}

/// A second publisher on the keyframe service (a fault, a stray process): its keyframe with
/// an absurd pose is refused, one with no valid depth is taken, and neither makes the
/// loop's own stream look as if keyframes had been dropped.
#[test]
fn a_stray_keyframe_publisher_neither_poisons_the_map_nor_fakes_drops() {
    let names = ServiceNames::with_prefix(&unique_prefix("straykf"));
    let mut consumer = KeyframeConsumer::<local::Service>::new(&names, 16).unwrap();
    let (mut lp, mut cam) = every_frame_a_keyframe(&names);
    let mut clock = SimClock::default();
    let mut rate = FixedRate::new(PERIOD_NS, 0);
    let node = vantage_sim_bridge::node::node::<local::Service>().unwrap();
    let len = frame_layout(32, 32, true).0;
    let stray = open_keyframe_service(&node, &names.keyframes)
        .unwrap()
        .publisher_builder()
        .initial_max_slice_len(len)
        .create()
        .unwrap();
    let send_stray = |index: u64, mut frame: FrameHeader, x: f32| {
        frame.world_from_camera.translation_m[0] = x;
        let header = KeyframeHeader {
            frame,
            keyframe_index: index,
            ..KeyframeHeader::default()
        };
        let mut sample = stray.loan_slice_uninit(len).unwrap().write_from_fn(|_| 0);
        *sample.user_header_mut() = header;
        sample.send().unwrap();
    };
    let mut log = PoseLog::default();
    for i in 0..6 {
        cam.publish(cam.header(clock.now_ns(), i as f32 * 0.1));
        lp.run_tick(&mut clock, &mut rate, |_, _| {}).unwrap();
        if i == 2 {
            let frame = cam.header(clock.now_ns(), 0.0);
            send_stray(7, frame, 1.0e30); // absurd pose: refused
            send_stray(1, frame, 0.5); // every depth sample 0 (invalid): taken, nothing to seed
        }
        consumer.drain(&mut log).unwrap();
    }
    assert_eq!(consumer.stats.rejected, 1);
    assert_eq!(consumer.stats.received, 7);
    assert_eq!(consumer.stats.dropped, 0, "{:?}", consumer.stats);
    assert!(log.poses.iter().all(|(_, p)| p.translation_m[0] < 1.0));
}

#[test]
fn the_mapper_thread_is_woken_for_every_keyframe() {
    let names = ServiceNames::with_prefix(&unique_prefix("mapperthread"));
    let mapper =
        MapperThread::spawn::<local::Service>(&names, 64, Box::new(PoseLog::default())).unwrap();
    let (mut lp, mut cam) = every_frame_a_keyframe(&names);
    let clock = SimClock::default();
    for i in 0..20u64 {
        cam.publish(cam.header(i, 0.0));
        lp.tick(&clock, |_, _| {}).unwrap();
    }
    let (stats, sink) = mapper.finish().unwrap();
    assert_eq!(stats.received, 20);
    assert_eq!(stats.dropped, 0);
    let log = sink.as_any().downcast_ref::<PoseLog>().unwrap();
    assert_eq!(log.poses.len(), 20);
}

#[test]
fn a_new_episode_voids_the_old_episodes_unanswered_action() {
    let policy = Sequence(vec![Primitive::MoveForward], 0);
    let (_, mut server, mut lp) = room_7("reset", 32, policy, LoopSettings::lock_step(32, 32));
    let mut clock = SimClock::default();
    server.publish_frame(0, ClockDomain::Virtual, 0).unwrap();
    let first = lp.tick(&clock, |_, _| {}).unwrap();
    assert!(first.action.is_some());
    // the bridge resets before answering: it drops the queued action, so no result comes
    clock.advance(PERIOD_NS);
    server.new_episode(None, 9, clock.now_ns()).unwrap();
    let second = lp.tick(&clock, |_, _| {}).unwrap();
    assert_ne!(second.episode, first.episode);
    assert!(
        second.action.is_some(),
        "the loop decides on the new episode's first frame instead of holding: {:?}",
        lp.counters
    );
    assert_eq!(lp.counters.held_ticks, 0);
    // and the new action is answered and credited as usual
    server.step_lock_step(clock.now_ns()).unwrap();
    clock.advance(PERIOD_NS);
    let third = lp.tick(&clock, |_, _| {}).unwrap();
    assert_eq!(
        third.credit.map(|c| c.action_sequence),
        Some(second.action_sequence)
    );
}

#[test]
fn the_lifecycle_is_new_start_ticks_stop() {
    let (names, _node, actions, mut lp) = watched_loop("lifecycle");
    let mut clock = SimClock::default();
    assert_eq!(lp.lifecycle(), Lifecycle::New);
    let early = lp.tick(&clock, |_, _| {}).unwrap_err();
    assert!(
        matches!(
            early,
            LoopError::NotRunning {
                state: Lifecycle::New,
                ..
            }
        ),
        "{early}"
    );
    assert!(early.to_string().contains("call `start`"), "{early}");

    // real-time start: the source is there, the warm-up tick consumes its first frame, and
    // the statistics start afterwards
    let mut cam = FakeCamera::<local::Service>::new(&names, 32, 32);
    cam.publish(cam.header(clock.now_ns(), 0.0));
    lp.start(&mut clock, Some(1_000_000_000), &AtomicBool::new(false))
        .unwrap();
    assert_eq!(lp.lifecycle(), Lifecycle::Running);
    assert_eq!(
        (lp.counters.ticks, lp.counters.frames),
        (0, 0),
        "reset after warm-up"
    );
    assert!(
        lp.start(&mut clock, None, &AtomicBool::new(false)).is_err(),
        "started once"
    );
    for _ in 0..3 {
        clock.advance(PERIOD_NS);
        cam.publish(cam.header(clock.now_ns(), 0.0));
        lp.tick(&clock, |_, _| {}).unwrap();
    }
    assert_eq!(lp.counters.frames, 3);

    lp.stop(&clock).unwrap();
    lp.stop(&clock).unwrap(); // idempotent: one stop on the wire
    assert_eq!(lp.lifecycle(), Lifecycle::Stopped);
    assert!(matches!(
        lp.tick(&clock, |_, _| {}),
        Err(LoopError::NotRunning {
            state: Lifecycle::Stopped,
            ..
        })
    ));
    assert_one_stop_last(&actions);
    assert_eq!(
        lp.counters.frames, 3,
        "counters stay readable for the report"
    );
}

#[test]
fn a_real_time_start_without_a_source_names_the_service() {
    let names = ServiceNames::with_prefix(&unique_prefix("nostart"));
    let mut lp = random_loop(&names, LoopSettings::default());
    let mut clock = SimClock::default();
    let e = lp
        .start(&mut clock, Some(500_000_000), &AtomicBool::new(false))
        .unwrap_err();
    assert!(matches!(e, LoopError::SourceAbsent { .. }), "{e}");
    assert!(e.to_string().contains(&names.frames), "{e}");
    assert_eq!(
        lp.lifecycle(),
        Lifecycle::New,
        "a failed start can be retried"
    );
}
