//! The per-step rewards on simulator frames: SIFT matching near and far, SSIM, pose novelty,
//! the keyframe rule (spinning versus walking), zero-keypoint frames. The episode-end
//! rewards are tested in vantage-lab (`tests/episode_rewards.rs`).

mod common;

use common::{frame_of, sim};
use vantage_recon::metrics::ssim_grey;
use vantage_runtime::reward::keyframe::{KeyframeConfig, SiftKeyframeScorer};
use vantage_runtime::reward::novelty::{grey_thumbnail, NoveltyConfig, NoveltyScorer, THUMB};
use vantage_runtime::reward::sift::{Features, SiftConfig, SiftEngine};
use vantage_runtime::reward::sift_matches::SiftMatchesScorer;
use vantage_runtime::reward::Scorer;
use vantage_sim_bridge::sim::agent::camera_pose;
use vantage_sim_bridge::wire::{FrameView, Pose, Primitive};

fn turned(p: &Pose, degrees: f32) -> Pose {
    let t = glam::Vec3::from_array(p.translation_m);
    let forward = p.rotation() * glam::Vec3::Z;
    let yaw = (-forward.x).atan2(-forward.z);
    camera_pose(t, yaw + degrees.to_radians())
}

#[test]
fn ten_degrees_apart_match_and_opposite_views_do_not() {
    let mut engine = SiftEngine::new(SiftConfig::default()).unwrap();
    for scene in [1u64, 4, 7] {
        let s = sim(scene, 2, 256);
        let k = s.config.intrinsics();
        let start = s.pose();
        let (mut a, mut b, mut c) = (
            Features::default(),
            Features::default(),
            Features::default(),
        );
        engine
            .detect(&s.render_at(&start).unwrap().rgb, 256, 256, &mut a)
            .unwrap();
        engine
            .detect(
                &s.render_at(&turned(&start, 10.0)).unwrap().rgb,
                256,
                256,
                &mut b,
            )
            .unwrap();
        engine
            .detect(
                &s.render_at(&turned(&start, 180.0)).unwrap().rgb,
                256,
                256,
                &mut c,
            )
            .unwrap();
        let near = engine.match_pair(&a, &b, &k, 256).unwrap();
        let far = engine.match_pair(&a, &c, &k, 256).unwrap();
        println!(
            "procedural:{scene}: 10° {near:?}, opposite {far:?} ({} keypoints)",
            a.len()
        );
        assert!(
            near.inliers >= 60,
            "procedural:{scene}: 10° apart: {near:?}"
        );
        assert!(far.inliers <= 15, "procedural:{scene}: opposite: {far:?}");
        assert!(near.inliers >= 4 * far.inliers.max(1));
    }
}

#[test]
fn ssim_of_a_frame_with_itself_is_one_and_lower_when_shifted() {
    let s = sim(7, 1, 256);
    let obs = s.observe().unwrap();
    let mut a = [0u8; THUMB * THUMB];
    grey_thumbnail(&obs.rgb, 256, 256, &mut a);
    assert!((ssim_grey(&a, &a, THUMB, THUMB) - 1.0).abs() < 1e-6);
    // the same image shifted by 16 pixels (two thumbnail pixels)
    let mut shifted = obs.rgb.clone();
    for y in 0..256 {
        let row = &mut shifted[y * 768..(y + 1) * 768];
        row.rotate_left(16 * 3);
    }
    let mut b = [0u8; THUMB * THUMB];
    grey_thumbnail(&shifted, 256, 256, &mut b);
    let s_shift = ssim_grey(&a, &b, THUMB, THUMB);
    let turned_view = s.render_at(&turned(&obs.world_from_camera, 10.0)).unwrap();
    grey_thumbnail(&turned_view.rgb, 256, 256, &mut b);
    let s_turn = ssim_grey(&a, &b, THUMB, THUMB);
    println!("SSIM: shifted 16 px {s_shift:.3}, turned 10° {s_turn:.3}");
    assert!(s_shift < 0.95, "{s_shift}");
    assert!(s_turn < 0.95, "{s_turn}");
}

#[test]
fn pose_novelty_respects_the_radius_and_image_novelty_repeats() {
    let s = sim(7, 1, 64);
    let k = s.config.intrinsics();
    let obs = s.observe().unwrap();
    let mut novelty = NoveltyScorer::new(NoveltyConfig {
        radius_m: 0.5,
        ..NoveltyConfig::default()
    });
    let base = obs.world_from_camera;
    let mut rewards = Vec::new();
    for (i, dx) in [0.0f32, 0.3, 0.9, 0.2, 1.5].iter().enumerate() {
        let mut o = obs.clone();
        o.world_from_camera.translation_m[0] = base.translation_m[0] + dx;
        let (h, p) = frame_of(&o, k, 64, 64, i as u64 + 1);
        rewards.push(
            novelty
                .score(&FrameView::new(&h, &p).unwrap())
                .unwrap()
                .reward,
        );
    }
    // same image every time: only the first is image-novel; positions 0, 0.9 and 1.5 are
    // at least 0.5 m from every earlier one, 0.3 and 0.2 are not
    assert_eq!(rewards, vec![1.0, 0.0, 0.5, 0.0, 0.5]);
    novelty.reset();
    let (h, p) = frame_of(&obs, k, 64, 64, 9);
    assert_eq!(
        novelty
            .score(&FrameView::new(&h, &p).unwrap())
            .unwrap()
            .reward,
        1.0
    );
}

#[test]
fn the_keyframe_rule_takes_fewer_keyframes_spinning_than_walking_a_loop() {
    let count = |script: &[Primitive]| {
        let mut s = sim(7, 2, 256);
        let k = s.config.intrinsics();
        let mut scorer =
            SiftKeyframeScorer::new(SiftConfig::default(), KeyframeConfig::default()).unwrap();
        let (mut keyframes, mut reward, mut collisions) = (0, 0.0, 0);
        for (i, p) in script.iter().enumerate() {
            let obs = s.observe().unwrap();
            let (h, payload) = frame_of(&obs, k, 256, 256, i as u64 + 1);
            let score = scorer
                .score(&FrameView::new(&h, &payload).unwrap())
                .unwrap();
            keyframes += score.keyframe as u32;
            reward += score.reward;
            collisions += s.step(*p).collided as u32;
        }
        (keyframes, reward, collisions)
    };
    let spin = vec![Primitive::TurnLeft; 48];
    let mut walk = Vec::new();
    for _ in 0..4 {
        walk.extend([Primitive::MoveForward; 3]);
        walk.extend([Primitive::TurnLeft; 9]);
    }
    let (spin_kf, spin_reward, _) = count(&spin);
    let (walk_kf, walk_reward, walk_collisions) = count(&walk);
    println!(
        "48 steps: spinning {spin_kf} keyframes (reward {spin_reward:.2}), walking a loop {walk_kf} keyframes (reward {walk_reward:.2}, {walk_collisions} collisions)"
    );
    assert!(spin_kf < walk_kf, "spin {spin_kf} vs walk {walk_kf}");
    assert!(
        spin_kf <= 1,
        "spinning in place adds no parallax: {spin_kf}"
    );
    assert!(spin_reward < walk_reward);
}

#[test]
fn black_saturated_and_flat_frames_score_zero_without_error() {
    let s = sim(7, 1, 64);
    let k = s.config.intrinsics();
    let mut obs = s.observe().unwrap();
    let mut scorers: Vec<Box<dyn Scorer>> = vec![
        Box::new(
            SiftKeyframeScorer::new(SiftConfig::default(), KeyframeConfig::default()).unwrap(),
        ),
        Box::new(SiftMatchesScorer::new(SiftConfig::default()).unwrap()),
    ];
    for (i, value) in [0u8, 255, 128, 0].iter().enumerate() {
        obs.rgb.fill(*value);
        let (h, p) = frame_of(&obs, k, 64, 64, i as u64 + 1);
        let frame = FrameView::new(&h, &p).unwrap();
        for sc in scorers.iter_mut() {
            let score = sc.score(&frame).unwrap();
            assert_eq!(score.reward, 0.0, "{}", sc.name());
            assert_eq!(score.keypoints, 0, "{}", sc.name());
            assert!(!score.keyframe, "{}", sc.name());
        }
    }
}

/// Measures the mean raw per-step reward of each term under the seeded random walk, the
/// constants of `reward::weighted::typical_per_step`. Slow; run on demand:
/// `cargo test --release -p vantage-runtime --test rewards calibrate -- --ignored --nocapture`.
#[test]
#[ignore]
fn calibrate_typical_per_step_rewards() {
    use rand::{Rng, SeedableRng};
    let steps = 200;
    let mut sums = [0.0f64; 3];
    let mut n = 0;
    for scene in 0..4u64 {
        let mut s = sim(scene, scene + 1, 256);
        let k = s.config.intrinsics();
        let mut scorers: [Box<dyn Scorer>; 3] = [
            Box::new(
                SiftKeyframeScorer::new(SiftConfig::default(), KeyframeConfig::default()).unwrap(),
            ),
            Box::new(SiftMatchesScorer::new(SiftConfig::default()).unwrap()),
            Box::new(NoveltyScorer::new(NoveltyConfig::default())),
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(scene);
        for i in 0..steps {
            let obs = s.observe().unwrap();
            let (h, p) = frame_of(&obs, k, 256, 256, i + 1);
            let frame = FrameView::new(&h, &p).unwrap();
            for (sum, sc) in sums.iter_mut().zip(scorers.iter_mut()) {
                *sum += sc.score(&frame).unwrap().reward as f64;
            }
            n += 1;
            s.step(Primitive::MOTIONS[rng.random_range(0..3)]);
        }
    }
    for (name, sum) in ["sift_keyframe", "sift_matches", "novelty"]
        .iter()
        .zip(sums)
    {
        println!("typical per-step {name}: {:.3}", sum / n as f64);
    }
}
