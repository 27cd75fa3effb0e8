//! Simulator frames are SIFT-friendly: ≥ 300 keypoints at 256² on ≥ 90 % of the frames of a
//! scripted walk, and frames 10° apart keep ≥ 50 essential-matrix RANSAC inliers.

use std::sync::Arc;
use vantage_runtime::reward::sift::{Features, SiftConfig, SiftEngine};
use vantage_sim_bridge::sim::{render::Gpu, SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::Primitive;

fn scenes() -> Vec<SceneSource> {
    let scenes = vantage_sim_bridge::assets::find("scenes").unwrap();
    let mut s: Vec<SceneSource> = (0..8).map(SceneSource::Procedural).collect();
    for f in [
        "godot-living-room.glb",
        "godot-room.glb",
        "habitat-simple-room.glb",
    ] {
        s.push(SceneSource::File(scenes.join(f)));
    }
    s
}

#[test]
fn scripted_walk_gives_sift_enough_to_hold_on_to() {
    std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    let gpu = Arc::new(Gpu::new().unwrap());
    let config = SiftConfig {
        working_width: 0,
        max_features: 0,
        ..SiftConfig::default()
    };
    let mut engine = SiftEngine::new(config).unwrap();
    let script = [
        Primitive::MoveForward,
        Primitive::TurnLeft,
        Primitive::MoveForward,
        Primitive::TurnRight,
        Primitive::TurnRight,
    ];
    let (mut frames, mut rich) = (0, 0);
    let mut worst_inliers = usize::MAX;
    let mut report = Vec::new();
    for source in scenes() {
        let mut sim = Simulator::with_gpu(gpu.clone(), &source, SimConfig::default(), 1).unwrap();
        let k = sim.config.intrinsics();
        let (mut prev, mut cur) = (Features::default(), Features::default());
        let mut scene_rich = 0;
        let mut single_turn = false;
        for step in 0..12 {
            let obs = sim.observe().unwrap();
            let n = engine.detect(&obs.rgb, 256, 256, &mut cur).unwrap();
            frames += 1;
            if n >= 300 {
                rich += 1;
                scene_rich += 1;
            }
            // compare with the previous frame when exactly one 10° turn lies between them
            if step > 0 && single_turn {
                let m = engine.match_pair(&prev, &cur, &k, 256).unwrap();
                worst_inliers = worst_inliers.min(m.inliers);
                assert!(
                    m.inliers >= 50,
                    "{source}: only {} inliers between frames 10° apart ({} ratio matches)",
                    m.inliers,
                    m.ratio_matches
                );
            }
            std::mem::swap(&mut prev, &mut cur);
            // walk on; facing a wall closer than 1 m (centre pixel) or after a collision, turn
            // away first, as the scripted baseline policy does
            let centre = obs.depth_m[128 * 256 + 128];
            let mut turned_away = centre > 0.0 && centre < 1.0;
            if turned_away {
                for _ in 0..9 {
                    sim.step(Primitive::TurnLeft);
                }
            }
            let action = script[step % script.len()];
            if sim.step(action).collided {
                turned_away = true;
                for _ in 0..9 {
                    sim.step(Primitive::TurnLeft);
                }
            }
            single_turn = !turned_away && action != Primitive::MoveForward;
        }
        report.push(format!("{source}: {scene_rich}/12"));
    }
    println!("frames with ≥300 keypoints: {rich}/{frames}; worst 10° inliers {worst_inliers}; {report:?}");
    assert!(
        rich * 10 >= frames * 9,
        "only {rich}/{frames} frames have ≥ 300 keypoints: {report:?}"
    );
}
