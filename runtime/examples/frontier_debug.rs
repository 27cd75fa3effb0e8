//! Runs the frontier policy on the embedded simulator without IPC and prints its grid:
//! `cargo run -p vantage-runtime --example frontier_debug -- [scene-seed] [start-seed] [steps]`.

use vantage_runtime::agents::{FrontierConfig, FrontierPolicy, Policy};
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::*;

fn main() -> anyhow::Result<()> {
    let args: Vec<u64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    let (scene, seed, steps) = (
        *args.first().unwrap_or(&7),
        *args.get(1).unwrap_or(&2),
        *args.get(2).unwrap_or(&100),
    );
    let (w, h) = (64u32, 64u32);
    let mut sim = Simulator::new(
        &SceneSource::Procedural(scene),
        SimConfig::sized(w, h),
        seed,
    )?;
    let mut policy = FrontierPolicy::new(FrontierConfig::default());
    let (len, depth_offset) = frame_layout(w, h, true);
    let mut payload = vec![0u8; len];
    let mut collided = false;
    for step in 0..steps {
        let obs = sim.observe()?;
        payload[..obs.rgb.len()].copy_from_slice(&obs.rgb);
        vantage_sim_bridge::wire::write_depth_mm(
            &obs.depth_m,
            &mut payload[depth_offset as usize..],
        );
        let header = FrameHeader {
            sequence: step + 1,
            episode_id: 1,
            world_from_camera: obs.world_from_camera,
            pose_quality: PoseQuality::GroundTruth as u32,
            intrinsics: sim.config.intrinsics(),
            width: w,
            height: h,
            depth_format: DepthFormat::U16Millimetres as u32,
            depth_offset,
            ..FrameHeader::default()
        };
        let frame = FrameView::new(&header, &payload)?;
        let p = policy.decide(&frame, collided);
        let t = obs.world_from_camera.translation_m;
        collided = sim.step(p).collided;
        if step % 10 == 0 || step + 1 == steps {
            println!(
                "step {step}: {p:?} at ({:.2}, {:.2}) collided {collided} idle {}",
                t[0], t[2], policy.idle_decisions
            );
        }
        if step + 1 == steps {
            println!("{}", policy.ascii(t[0], t[2], 30));
        }
    }
    Ok(())
}
