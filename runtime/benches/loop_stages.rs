//! Micro-benchmarks of the loop's per-tick pieces on a simulator frame (procedural room 7,
//! 256² RGB-D): frame validation, the learned policy's decision (observation + CNN), the
//! novelty thumbnail, SIFT detect and SIFT match (ratio test + essential-matrix RANSAC) at the
//! loop's default working width, and the viewer's tap (`--rerun`) on the tick. `cargo bench -p vantage-runtime --bench loop_stages`;
//! `cargo test --benches` runs each once. System-level figures are `vantage bench`.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use vantage_runtime::agents::learned::{Choice, LearnedPolicy};
use vantage_runtime::agents::Policy;
use vantage_runtime::reward::novelty::{grey_thumbnail, THUMB};
use vantage_runtime::reward::sift::{Features, SiftConfig, SiftEngine};
use vantage_sim_bridge::sim::agent::camera_pose;
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::{
    frame_layout, write_depth_mm, DepthFormat, FrameHeader, FrameView, PixelFormat,
};

const SIZE: u32 = 256;

/// A frame as the bridge publishes it: colour, then depth in u16 millimetres.
fn frame(sim: &Simulator, yaw_deg: f32) -> (FrameHeader, Vec<u8>) {
    let yaw = sim.agent.yaw_rad + yaw_deg.to_radians();
    let obs = sim
        .render_at(&camera_pose(sim.pose().translation(), yaw))
        .unwrap();
    let (len, off) = frame_layout(SIZE, SIZE, true);
    let mut payload = vec![0u8; len];
    payload[..obs.rgb.len()].copy_from_slice(&obs.rgb);
    write_depth_mm(&obs.depth_m, &mut payload[off as usize..]);
    let header = FrameHeader {
        width: SIZE,
        height: SIZE,
        pixel_format: PixelFormat::Rgb8 as u32,
        depth_format: DepthFormat::U16Millimetres as u32,
        depth_offset: off,
        world_from_camera: obs.world_from_camera,
        intrinsics: sim.config.intrinsics(),
        ..FrameHeader::default()
    };
    (header, payload)
}

fn stages(c: &mut Criterion) {
    let sim = Simulator::new(&SceneSource::Procedural(7), SimConfig::sized(SIZE, SIZE), 1)
        .expect("the embedded simulator starts (lavapipe or a GPU)");
    let (ha, pa) = frame(&sim, 0.0);
    let (_, pb) = frame(&sim, 10.0);
    let mut group = c.benchmark_group(format!("loop_{SIZE}px"));
    group.sample_size(20);
    group.bench_function("frame_validate", |b| {
        b.iter(|| {
            FrameView::new(black_box(&ha), black_box(&pa))
                .unwrap()
                .header
                .sequence
        })
    });
    let view = FrameView::new(&ha, &pa).unwrap();
    let checkpoint = vantage_runtime::agents::learned::resolve_checkpoint(std::path::Path::new(
        "policies/goal_sector",
    ));
    // the default policy as it ships: a network decision every 8th call, the planner's
    // step on the others
    let mut policy = LearnedPolicy::from_checkpoint(&checkpoint, Choice::Sample, 0)
        .expect("the committed policy loads");
    group.bench_function("policy_decide", |b| {
        b.iter(|| policy.decide(black_box(&view), false))
    });
    let mut thumb = [0u8; THUMB * THUMB];
    group.bench_function("novelty_thumbnail", |b| {
        b.iter(|| grey_thumbnail(black_box(&pa), SIZE as usize, SIZE as usize, &mut thumb))
    });
    let mut engine = SiftEngine::new(SiftConfig::default()).unwrap();
    let (mut fa, mut fb) = (Features::default(), Features::default());
    engine.detect(&pa, SIZE, SIZE, &mut fa).unwrap();
    group.bench_function("sift_detect", |b| {
        b.iter(|| engine.detect(black_box(&pb), SIZE, SIZE, &mut fb).unwrap())
    });
    let k = sim.config.intrinsics();
    group.bench_function("sift_match", |b| {
        b.iter(|| engine.match_pair(&fa, &fb, &k, SIZE).unwrap().inliers)
    });
    // the viewer's tap (`--rerun`): its whole cost on the tick, image and depth copied,
    // the frontier agent's map copied every 10th tick (as in a run), a
    // consumer recycling the slots (as the logging thread)
    let (mut tap, rx) =
        vantage_runtime::tap::tap(vantage_runtime::tap::TapConfig::for_frames(SIZE, SIZE));
    let mut frontier = vantage_runtime::agents::FrontierPolicy::new(Default::default());
    frontier.decide(&view, false);
    let score = vantage_runtime::reward::Score::default();
    let outcome = vantage_runtime::onboard::TickOutcome::default();
    let mut tick = 0u64;
    group.bench_function("viewer_tap", |b| {
        b.iter(|| {
            tick += 1;
            tap.frame(black_box(&view), &score);
            tap.agent(&frontier);
            tap.tick(tick, &outcome);
            if let vantage_runtime::tap::Received::Record(r) =
                rx.recv_timeout(std::time::Duration::ZERO)
            {
                rx.recycle(r);
            }
        })
    });
    group.finish();
}

criterion_group!(benches, stages);
criterion_main!(benches);
