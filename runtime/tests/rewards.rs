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
use vantage_runtime::reward::surface::{SurfaceConfig, SurfaceScorer};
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

/// The novelty rewards of a path of camera centres (offsets along +x and +z from the
/// scene's start, metres, yaw in degrees), every frame the same image.
fn novelty_of(path: &[(f32, f32, f32)]) -> Vec<f32> {
    let s = sim(7, 1, 64);
    let k = s.config.intrinsics();
    let obs = s.observe().unwrap();
    let mut novelty = NoveltyScorer::new(NoveltyConfig::default());
    let base = obs.world_from_camera;
    path.iter()
        .enumerate()
        .map(|(i, &(dx, dz, yaw))| {
            let mut o = obs.clone();
            let t = base.translation() + glam::Vec3::new(dx, 0.0, dz);
            o.world_from_camera = turned(&camera_pose(t, 0.0), yaw);
            let (h, p) = frame_of(&o, k, 64, 64, i as u64 + 1);
            novelty
                .score(&FrameView::new(&h, &p).unwrap())
                .unwrap()
                .reward
        })
        .collect()
}

#[test]
fn pose_novelty_fires_walking_into_new_space_and_not_standing_spinning_or_dithering() {
    let step = 0.25;
    // a straight walk: every second 0.25 m step leaves the last place's 0.45 m
    let walk: Vec<_> = (0..9).map(|i| (i as f32 * step, 0.0, 0.0)).collect();
    assert_eq!(
        novelty_of(&walk),
        vec![0.0, 0.0, 0.5, 0.0, 0.5, 0.0, 0.5, 0.0, 0.5],
        "the first frame answers no action; the same image is never novel again"
    );
    // a full turn on the spot, 10° a step
    let spin: Vec<_> = (0..36).map(|i| (0.0, 0.0, 10.0 * i as f32)).collect();
    assert!(novelty_of(&spin).iter().all(|&r| r == 0.0));
    // standing still
    assert!(novelty_of(&[(0.0, 0.0, 0.0); 10]).iter().all(|&r| r == 0.0));
    // back and forth over one metre, three times: only the first pass is new
    let mut dither = Vec::new();
    for _ in 0..3 {
        dither.extend((0..4).map(|i| (i as f32 * step, 0.0, 0.0)));
        dither.extend((0..4).map(|i| ((4 - i) as f32 * step, 0.0, 0.0)));
    }
    let r = novelty_of(&dither);
    assert_eq!(
        r[..5].iter().sum::<f32>(),
        1.0,
        "{r:?}: 0.5 m and 1.0 m are new"
    );
    assert!(r[5..].iter().all(|&x| x == 0.0), "{r:?}");
    // sideways, a walk parallel to the first one 0.5 m away is new
    let parallel: Vec<_> = walk
        .iter()
        .map(|&(x, _, _)| (x, 0.0, 0.0))
        .chain(walk.iter().rev().map(|&(x, _, _)| (x, 0.5, 0.0)))
        .collect();
    let r = novelty_of(&parallel);
    assert!(r[9..].iter().sum::<f32>() >= 2.0, "{r:?}");
}

#[test]
fn novelty_forgets_the_episode_on_reset_and_image_novelty_repeats() {
    let s = sim(7, 1, 64);
    let k = s.config.intrinsics();
    let obs = s.observe().unwrap();
    let mut novelty = NoveltyScorer::new(NoveltyConfig::default());
    let score = |n: &mut NoveltyScorer, o: &vantage_sim_bridge::sim::Observation, seq: u64| {
        let (h, p) = frame_of(o, k, 64, 64, seq);
        n.score(&FrameView::new(&h, &p).unwrap()).unwrap().reward
    };
    let turned_view = s.render_at(&turned(&obs.world_from_camera, 90.0)).unwrap();
    let n = &mut novelty;
    assert_eq!(score(n, &obs, 1), 0.0, "the first frame");
    assert_eq!(
        score(n, &turned_view, 2),
        0.5,
        "a new view from the same place"
    );
    assert_eq!(score(n, &obs, 3), 0.0, "the first view again");
    n.reset();
    assert_eq!(
        score(n, &turned_view, 4),
        0.0,
        "a new episode's first frame"
    );
    assert_eq!(score(n, &obs, 5), 0.5, "new again after the reset");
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
fn after_a_relocalisation_the_baseline_is_measured_from_the_new_reference() {
    let s = sim(7, 2, 256);
    let k = s.config.intrinsics();
    let start = s.pose();
    let mut scorer =
        SiftKeyframeScorer::new(SiftConfig::default(), KeyframeConfig::default()).unwrap();
    // views rendered from the start, labelled with the poses the scorer gates on
    let mut score = |yaw: f32, x: f32, seq: u64| {
        let mut o = s.render_at(&turned(&start, yaw)).unwrap();
        o.world_from_camera.translation_m[0] = start.translation_m[0] + x;
        let (h, p) = frame_of(&o, k, 256, 256, seq);
        scorer.score(&FrameView::new(&h, &p).unwrap()).unwrap()
    };
    assert!(score(0.0, 0.0, 1).keyframe, "the first matchable view");
    // the opposite view, 1 m on: nothing matches, so the reference restarts from it
    let lost = score(180.0, 1.0, 2);
    assert!(!lost.keyframe && lost.inliers < 15, "{lost:?}");
    // 10° on from the new reference and 5 cm from it (1.05 m from the old keyframe): a
    // quarter of the 0.2 m baseline, so at most a quarter of the band's reward
    let near = score(190.0, 1.05, 3);
    println!("after the relocalisation: {near:?}");
    assert!(near.inliers >= 15, "still matchable: {near:?}");
    assert!(!near.keyframe, "5 cm of parallax is no keyframe: {near:?}");
    assert!(
        near.reward <= 0.25 + 1e-6,
        "gated from the new reference: {near:?}"
    );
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

/// The mean raw per-step reward of each term under the seeded random walk at the training
/// size — 200 steps on each of procedural scenes 0–3, 128² frames, default settings — must be
/// the constant `reward::weighted::typical_per_step` divides by, within 10 %: a scorer whose
/// scale changed (or constants measured at another size, as the 256² ones were) fails here.
/// `cargo test --release -p vantage-runtime --test rewards typical -- --nocapture` prints them.
#[test]
fn typical_per_step_rewards_are_the_constants_weighted_divides_by() {
    use rand::{Rng, SeedableRng};
    use vantage_runtime::reward::weighted::typical_per_step;
    let (steps, size) = (200, 128);
    let names = ["sift_keyframe", "sift_matches", "novelty", "surface"];
    let mut sums = [0.0f64; 4];
    let mut n = 0;
    for scene in 0..4u64 {
        let mut s = sim(scene, scene + 1, size);
        let k = s.config.intrinsics();
        let mut scorers: [Box<dyn Scorer>; 4] = [
            Box::new(
                SiftKeyframeScorer::new(SiftConfig::default(), KeyframeConfig::default()).unwrap(),
            ),
            Box::new(SiftMatchesScorer::new(SiftConfig::default()).unwrap()),
            Box::new(NoveltyScorer::new(NoveltyConfig::default())),
            Box::new(SurfaceScorer::new(SurfaceConfig::default())),
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(scene);
        for i in 0..steps {
            let obs = s.observe().unwrap();
            let (h, p) = frame_of(&obs, k, size, size, i + 1);
            let frame = FrameView::new(&h, &p).unwrap();
            for (sum, sc) in sums.iter_mut().zip(scorers.iter_mut()) {
                *sum += sc.score(&frame).unwrap().reward as f64;
            }
            n += 1;
            s.step(Primitive::MOTIONS[rng.random_range(0..3)]);
        }
    }
    let measured: Vec<f32> = sums.iter().map(|s| (s / n as f64) as f32).collect();
    for (name, &measured) in names.iter().zip(&measured) {
        let constant = typical_per_step(name);
        println!("typical per-step {name}: measured {measured:.4}, constant {constant:.4}");
    }
    for (name, &measured) in names.iter().zip(&measured) {
        let constant = typical_per_step(name);
        assert!(
            (measured / constant - 1.0).abs() <= 0.10,
            "{name}: the random walk's mean per-step reward is {measured:.3}, \
             typical_per_step says {constant:.3}: recalibrate"
        );
    }
}
