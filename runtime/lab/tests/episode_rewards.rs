//! The episode-end rewards on simulator frames: COLMAP registration of a smooth walk versus
//! random jumps, a missing COLMAP, the PSNR reward against map quality, the study's schedule.

#[path = "../../tests/common/mod.rs"]
mod common;

use common::sim;
use vantage_lab::episode::colmap::ColmapReward;
use vantage_lab::episode::reward::*;
use vantage_lab::episode::EpisodeError;
use vantage_sim_bridge::sim::agent::camera_pose;
use vantage_sim_bridge::sim::Simulator;
use vantage_sim_bridge::wire::Pose;

fn capture(s: &Simulator, poses: &[Pose]) -> EpisodeCapture {
    EpisodeCapture {
        width: s.config.width,
        height: s.config.height,
        intrinsics: s.config.intrinsics(),
        frames: poses
            .iter()
            .map(|p| CapturedFrame {
                rgb: s.render_at(p).unwrap().rgb,
                world_from_camera: *p,
            })
            .collect(),
    }
}

#[test]
fn colmap_registers_most_of_a_smooth_walk_and_few_random_jumps() {
    let s = sim(7, 2, 256);
    // 40 frames, as the evaluation's COLMAP condition gives them (every frame of a capture,
    // sequential matching, at 256²): a walk of 5 cm a frame along the start's freest
    // heading, panning ±15° as it goes
    let start = s.pose().translation();
    let free_run = |yaw: f32| {
        let d = glam::Vec2::new(-yaw.sin(), -yaw.cos());
        (1..=50)
            .take_while(|&k| {
                let p = glam::Vec2::new(start.x, start.z) + d * (k as f32 * 0.05);
                s.free.is_free(p.x, p.y)
            })
            .count()
    };
    let heading = (0..16)
        .map(|k| k as f32 * std::f32::consts::TAU / 16.0)
        .max_by_key(|&y| free_run(y))
        .unwrap();
    assert!(free_run(heading) >= 40, "a 2 m free walk from the start");
    let smooth: Vec<Pose> = (0..40)
        .map(|i| {
            let d = glam::Vec3::new(-heading.sin(), 0.0, -heading.cos());
            let pan = 15f32.to_radians() * (i as f32 * 0.3).sin();
            camera_pose(start + d * (i as f32 * 0.05), heading + pan)
        })
        .collect();
    let jumps = s.held_out_poses(12, 99, glam::Vec2::ZERO, 0.0);
    let glog_before = glog_files();
    let mut colmap = ColmapReward {
        keep_workspace: std::env::var_os("VANTAGE_COLMAP_WORKSPACE").map(Into::into),
        ..ColmapReward::default()
    };
    let walk = colmap.evaluate(&capture(&s, &smooth)).unwrap();
    let random = colmap.evaluate(&capture(&s, &jumps)).unwrap();
    println!(
        "COLMAP registered: smooth walk {}/40, random jumps {}/12",
        walk.raw, random.raw
    );
    assert!(walk.normalised >= 0.8, "smooth walk: {walk:?}");
    assert!(random.normalised <= 0.5, "random jumps: {random:?}");
    // COLMAP's glog lines went to the run's own logs, not into the system temp folder
    let left: Vec<_> = glog_files().difference(&glog_before).cloned().collect();
    assert!(
        left.is_empty(),
        "COLMAP left glog files in the temp folder: {left:?}"
    );
}

/// glog's log files (`colmap.<host>.<user>.log.<level>.<time>`) in the system temp folder.
fn glog_files() -> std::collections::BTreeSet<std::path::PathBuf> {
    std::fs::read_dir(std::env::temp_dir())
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("colmap.") && n.contains(".log"))
        })
        .collect()
}

#[test]
fn a_missing_colmap_names_the_package() {
    let s = sim(7, 2, 64);
    let mut colmap = ColmapReward {
        binary: "/nonexistent/colmap".into(),
        ..ColmapReward::default()
    };
    let err = colmap.evaluate(&capture(&s, &[s.pose()])).unwrap_err();
    assert!(matches!(err, EpisodeError::Colmap(_)));
    assert!(err.to_string().contains("apt-get install colmap"), "{err}");
}

/// Ground truth from the simulator; the "map" adds a fixed ±amplitude pattern to it.
struct Truth(Simulator);
impl ViewRenderer for Truth {
    fn render(&mut self, pose: &Pose, _: &ViewCamera, rgb: &mut [u8]) -> Result<(), String> {
        rgb.copy_from_slice(&self.0.render_at(pose).map_err(|e| e.to_string())?.rgb);
        Ok(())
    }
}
struct NoisyMap(Simulator, u8);
impl ViewRenderer for NoisyMap {
    fn render(&mut self, pose: &Pose, _: &ViewCamera, rgb: &mut [u8]) -> Result<(), String> {
        let obs = self.0.render_at(pose).map_err(|e| e.to_string())?;
        for (i, (o, t)) in rgb.iter_mut().zip(&obs.rgb).enumerate() {
            *o = if i % 2 == 0 {
                t.saturating_add(self.1)
            } else {
                t.saturating_sub(self.1)
            };
        }
        Ok(())
    }
}

#[test]
fn psnr_reward_follows_map_quality() {
    let held_out = sim(7, 2, 64).held_out_poses(4, 5, glam::Vec2::ZERO, 0.0);
    let episode = capture(&sim(7, 2, 64), &[]);
    let mut good = PsnrReward::new(
        NoisyMap(sim(7, 2, 64), 2),
        Truth(sim(7, 2, 64)),
        held_out.clone(),
    );
    let mut bad = PsnrReward::new(NoisyMap(sim(7, 2, 64), 20), Truth(sim(7, 2, 64)), held_out);
    let (g, b) = (
        good.evaluate(&episode).unwrap(),
        bad.evaluate(&episode).unwrap(),
    );
    println!("PSNR: ±2 map {:.2} dB, ±20 map {:.2} dB", g.raw, b.raw);
    // ±a on every byte is MSE a² (less where saturation clips): PSNR ≥ 20·log10(255/a)
    assert!(
        g.raw >= 20.0 * (255.0f32 / 2.0).log10() - 0.01 && g.raw < 50.0,
        "{g:?}"
    );
    assert!(
        b.raw >= 20.0 * (255.0f32 / 20.0).log10() - 0.01 && b.raw < 25.0,
        "{b:?}"
    );
    assert!(g.normalised > b.normalised);
}

#[test]
fn the_study_schedule_runs_psnr_every_25_updates_instead_of_colmap() {
    use vantage_lab::episode::terms::{EpisodeRewardConfig, EpisodeRewards};
    use vantage_lab::episode::EpisodeTerm::{Colmap, Psnr};
    let config = EpisodeRewardConfig::default();
    let both = EpisodeRewards::new(&[(1.0, Colmap), (1.0, Psnr)], config.clone());
    let due: Vec<_> = (0..75).map(|u| both.due(u)).collect();
    let psnr: Vec<usize> = (0..75).filter(|&u| due[u].psnr).collect();
    assert_eq!(psnr, vec![0, 25, 50]);
    assert!(
        due.iter().all(|d| d.colmap != d.psnr),
        "one term an update, never both"
    );
    let colmap_only = EpisodeRewards::new(&[(1.0, Colmap)], config.clone());
    assert!(
        (0..75).all(|u| colmap_only.due(u).colmap),
        "alone, COLMAP runs every update"
    );
    let psnr_only = EpisodeRewards::new(&[(1.0, Psnr)], config.clone());
    assert_eq!((0..75).filter(|&u| psnr_only.due(u).any()).count(), 3);
    let none = EpisodeRewards::new(&[], config);
    assert!((0..75).all(|u| !none.due(u).any()));
}
