//! Runs the frontier policy on the embedded simulator without IPC and prints its grid:
//! `cargo run -p vantage-runtime --example frontier_debug -- [scene-seed] [start-seed] [steps]`.

use vantage_runtime::agents::{FrontierConfig, FrontierPolicy, Policy};
use vantage_sim_bridge::wire::FrameView;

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
    let mut sim = vantage_testkit::sim(scene, w, h, seed);
    let mut policy = FrontierPolicy::new(FrontierConfig::default());
    let mut collided = false;
    for step in 0..steps {
        let obs = sim.observe()?;
        let (header, payload) =
            vantage_testkit::frame_of(&obs, sim.config.intrinsics(), w, h, step + 1);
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
