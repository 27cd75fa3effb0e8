//! Prints SIFT overlap (inliers / reference keypoints) against a fixed reference frame as the
//! agent walks forward or turns, to calibrate the keyframe thresholds:
//! `cargo run --release -p vantage-runtime --example overlap_probe -- [scene-seed] [start-seed]`.

use vantage_runtime::reward::sift::{Features, SiftConfig, SiftEngine};
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::Primitive;

fn main() -> anyhow::Result<()> {
    let args: Vec<u64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    let (scene, seed) = (*args.first().unwrap_or(&7), *args.get(1).unwrap_or(&1));
    let mut engine = SiftEngine::new(SiftConfig::default())?;
    for (label, primitive) in [
        ("forward", Primitive::MoveForward),
        ("turn", Primitive::TurnLeft),
    ] {
        let mut sim = Simulator::new(&SceneSource::Procedural(scene), SimConfig::default(), seed)?;
        let k = sim.config.intrinsics();
        let mut reference = Features::default();
        let obs = sim.observe()?;
        engine.detect(&obs.rgb, 256, 256, &mut reference)?;
        let mut line = format!("{label:8} ref {} kp:", reference.len());
        for _ in 0..10 {
            let collided = sim.step(primitive).collided;
            let obs = sim.observe()?;
            let mut cur = Features::default();
            engine.detect(&obs.rgb, 256, 256, &mut cur)?;
            let m = engine.match_pair(&reference, &cur, &k, 256)?;
            line += &format!(
                " {:.2}{}",
                m.inliers as f32 / reference.len().max(1) as f32,
                if collided { "c" } else { "" }
            );
        }
        println!("{line}");
    }
    Ok(())
}
