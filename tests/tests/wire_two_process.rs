//! A frame with a depth plane and an action cross a process boundary over `ipc::Service`
//! with every header field and pixel intact.

use iceoryx2::prelude::*;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use vantage_sim_bridge::wire::*;
use vantage_testkit::{pattern_depth, pattern_rgb, unique_prefix};

#[test]
fn frame_and_action_cross_processes_intact() {
    let prefix = unique_prefix("wire");
    let names = ServiceNames::with_prefix(&prefix);
    let node = vantage_sim_bridge::node::node::<ipc::Service>().unwrap();
    let frames = open_frame_service(&node, &names.frames).unwrap();
    let actions = open_action_service(&node, &names.actions).unwrap();
    let subscriber = frames.subscriber_builder().create().unwrap();
    let publisher = actions.publisher_builder().create().unwrap();

    let child = Command::new(env!("CARGO_BIN_EXE_wire_peer"))
        .arg(&prefix)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();

    let deadline = Instant::now() + Duration::from_secs(20);
    let mut checked = None;
    while checked.is_none() && Instant::now() < deadline {
        while let Some(sample) = subscriber.receive().unwrap() {
            let header = sample.user_header();
            let view = FrameView::new(header, sample.payload()).expect("valid frame");
            assert_eq!(header.protocol_version, PROTOCOL_VERSION);
            assert_eq!(header.capture_timestamp_ns, 1_000 + header.sequence);
            assert_eq!(header.answers_action, 77);
            assert_eq!(header.episode_id, 5);
            assert_eq!(header.world_from_camera.translation_m, [1.0, 1.5, -2.0]);
            assert_eq!(
                header.world_from_camera.rotation_xyzw,
                [0.0, 0.70710677, 0.0, 0.70710677]
            );
            assert_eq!(view.pose_quality(), PoseQuality::GroundTruth);
            assert_eq!(
                header.intrinsics,
                Intrinsics::from_hfov(64, 48, 90f32.to_radians())
            );
            assert_eq!((header.width, header.height), (64, 48));
            assert_eq!(view.rgb.len(), 64 * 48 * 3);
            for (i, &b) in view.rgb.iter().enumerate() {
                assert_eq!(b, pattern_rgb(i, header.sequence), "colour byte {i}");
            }
            let depth = view.depth_mm.expect("depth plane");
            assert_eq!(depth.len(), 64 * 48);
            for (i, &d) in depth.iter().enumerate() {
                assert_eq!(d, pattern_depth(i), "depth sample {i}");
            }
            checked = Some(header.sequence);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let frame = checked.expect("no frame from the child process within 20 s");

    let mut sent = Action::new(42, Primitive::TurnRight, frame, 123_456_789);
    sent.time_to_live_ns = 500_000_000;
    let out = {
        // the child polls; keep sending until it has picked one up and exited
        let mut child = child;
        loop {
            publisher.send_copy(sent).unwrap();
            if let Some(status) = child.try_wait().unwrap() {
                assert!(status.success(), "child failed: {status}");
                break;
            }
            assert!(
                Instant::now() < deadline + Duration::from_secs(10),
                "child never got the action"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        let mut s = String::new();
        std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut s).unwrap();
        s
    };
    let expected = format!(
        "{} {} {} {} {} {}",
        PROTOCOL_VERSION,
        Primitive::TurnRight as u32,
        42,
        123_456_789,
        frame,
        500_000_000
    );
    assert_eq!(out.trim(), expected);
}
