//! The bridge server over `ipc`: a subscriber receives frames whose pixels match an
//! in-process render at the pose in their header, lock-step answers each action with one
//! frame, bad or stale actions are counted rejections, and a restarted loop's actions
//! (another publisher, counting from 1 again) are taken.

use iceoryx2::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use vantage_sim_bridge::node::subscriber;
use vantage_sim_bridge::server::{BridgeConfig, BridgeServer};
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::*;
use vantage_testkit::unique_prefix;

fn config() -> SimConfig {
    SimConfig::sized(64, 64)
}

fn next_frame(
    sub: &iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], FrameHeader>,
) -> (FrameHeader, Vec<u8>) {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(s) = sub.receive().unwrap() {
            return (*s.user_header(), s.payload().to_vec());
        }
        assert!(Instant::now() < deadline, "no frame within 30 s");
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn frames_match_an_in_process_render_and_lock_step_answers_actions() {
    std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    let prefix = unique_prefix("bridge");
    let names = ServiceNames::with_prefix(&prefix);
    let source = SceneSource::Procedural(7);
    let stop = Arc::new(AtomicBool::new(false));
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let frames = open_frame_service(&node, &names.frames).unwrap();
    let sub = frames.subscriber_builder().create().unwrap();
    let actions = open_action_service(&node, &names.actions)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let results =
        subscriber(&open_step_result_service(&node, &names.step_results).unwrap()).unwrap();

    let server = {
        let (names, source, stop) = (names.clone(), source.clone(), stop.clone());
        std::thread::spawn(move || {
            let sim = Simulator::new(&source, config(), 3).unwrap();
            let mut server =
                BridgeServer::<ipc::Service>::new(sim, BridgeConfig::lock_step(names)).unwrap();
            server.serve(&stop).unwrap();
            server.stats
        })
    };
    let reference = Simulator::new(&source, config(), 3).unwrap();

    let check = |h: &FrameHeader, payload: &[u8]| {
        let view = FrameView::new(h, payload).unwrap();
        let obs = reference.render_at(&h.world_from_camera).unwrap();
        assert!(
            view.rgb == &obs.rgb[..],
            "frame {} differs from the in-process render",
            h.sequence
        );
        let depth = view.depth_mm.unwrap();
        for (mm, m) in depth.iter().zip(&obs.depth_m) {
            let expect = if *m > 0.0 {
                (m * 1000.0).round().clamp(1.0, 65535.0) as u16
            } else {
                0
            };
            assert_eq!(*mm, expect);
        }
    };
    let (first, payload) = next_frame(&sub);
    check(&first, &payload);
    assert_eq!(first.answers_action, 0);

    let script = [
        Primitive::MoveForward,
        Primitive::TurnLeft,
        Primitive::MoveForward,
    ];
    let mut decided_on = first.sequence;
    for (i, p) in script.iter().enumerate() {
        let seq = i as u64 + 1;
        actions
            .send_copy(Action::new(seq, *p, decided_on, 0))
            .unwrap();
        let (h, payload) = next_frame(&sub);
        assert_eq!(
            h.answers_action, seq,
            "lock-step: the next frame answers the action"
        );
        check(&h, &payload);
        decided_on = h.sequence;
    }
    // bad actions: an unknown primitive and a frame never published are rejected, counted
    let mut bad = Action::new(10, Primitive::MoveForward, decided_on, 0);
    bad.primitive = 99;
    actions.send_copy(bad).unwrap();
    actions
        .send_copy(Action::new(
            11,
            Primitive::MoveForward,
            decided_on + 1000,
            0,
        ))
        .unwrap();
    // a stale action of the same driver is rejected too
    actions
        .send_copy(Action::new(2, Primitive::TurnLeft, decided_on, 0))
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut rejected = 0;
    while rejected < 3 && Instant::now() < deadline {
        while let Some(r) = results.receive().unwrap() {
            rejected += (r.payload().motion_state == MotionState::Rejected as u32) as usize;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(rejected, 3);
    // a restarted loop (another publisher) counts from 1 again: taken, not stale
    drop(actions);
    let restarted = open_action_service(&node, &names.actions)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    restarted
        .send_copy(Action::new(1, Primitive::TurnRight, decided_on, 0))
        .unwrap();
    let (h, _) = next_frame(&sub);
    assert_eq!(h.answers_action, 1, "the restarted loop's first action ran");
    stop.store(true, Ordering::Relaxed);
    let stats = server.join().unwrap();
    assert_eq!(stats.rejected, 3);
    assert_eq!(stats.actions, 4);
}
