//! A camera source in its own process, for the two-process wire test: publishes one frame
//! with a depth plane (test pattern) until it receives an action, then prints that action's
//! fields on stdout and exits.

use iceoryx2::prelude::*;
use std::time::{Duration, Instant};
use vantage_sim_bridge::wire::*;
use vantage_testkit::{pattern_depth, pattern_rgb};

fn main() {
    let prefix = std::env::args()
        .nth(1)
        .expect("usage: wire_peer <service-prefix>");
    let names = ServiceNames::with_prefix(&prefix);
    let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
    let frames = open_frame_service(&node, &names.frames).expect("frame service");
    let actions = open_action_service(&node, &names.actions).expect("action service");
    let (w, h) = (64u32, 48u32);
    let (len, depth_offset) = frame_layout(w, h, true);
    let publisher = frames
        .publisher_builder()
        .initial_max_slice_len(len)
        .allocation_strategy(AllocationStrategy::Static)
        .create()
        .expect("publisher");
    let subscriber = actions.subscriber_builder().create().expect("subscriber");

    let deadline = Instant::now() + Duration::from_secs(20);
    let mut sequence = 0u64;
    while Instant::now() < deadline {
        sequence += 1;
        let mut sample = publisher.loan_slice_uninit(len).expect("loan");
        *sample.user_header_mut() = FrameHeader {
            sequence,
            capture_timestamp_ns: 1_000 + sequence,
            answers_action: 77,
            episode_id: 5,
            ..FrameHeader::rgbd(
                w,
                h,
                Intrinsics::from_hfov(w, h, 90f32.to_radians()),
                Pose {
                    translation_m: [1.0, 1.5, -2.0],
                    rotation_xyzw: [0.0, 0.70710677, 0.0, 0.70710677],
                },
            )
        };
        let colour_len = depth_offset as usize;
        let sample = sample.write_from_fn(|i| {
            if i < colour_len {
                pattern_rgb(i, sequence)
            } else {
                let d = pattern_depth((i - colour_len) / 2).to_ne_bytes();
                d[(i - colour_len) % 2]
            }
        });
        sample.send().expect("send");
        if let Some(action) = subscriber.receive().expect("receive") {
            let a = action.payload();
            println!(
                "{} {} {} {} {} {}",
                a.protocol_version,
                a.primitive,
                a.sequence,
                a.timestamp_ns,
                a.decided_on_frame,
                a.time_to_live_ns
            );
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    eprintln!("wire_peer: no action received within 20 s");
    std::process::exit(2);
}
