//! Evaluation against a simulator in another process — `vantage sim --mode lock-step` or the
//! Python bridge serving Habitat-Sim — over `ipc` and the control service: a new seeded
//! episode, the agent's capture through the real loop (each step waits for the frame that
//! answers its action), the keyframes fitted by the same map budget, held-out views rendered
//! by the bridge at seeded navigable poses at least `held_out_min_distance_m` from the
//! start (the bridge draws them: the driver knows nothing of its free space), as
//! [`super::evaluate`] draws them from the embedded simulator.
//!
//! What differs from [`super::evaluate`], because the bridge shares no scene geometry: there
//! is no surface coverage and no COLMAP condition.

use super::fit::{HeldOut, MapFit, ViewScores};
use super::{agent, EvalError, EvalRun, EvalSettings};
pub use crate::bridge_driver::Timeouts;
use crate::bridge_driver::{BridgeDriver, TICK_NS};
use crate::seeds::derive_seed;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use vantage_runtime::clock::SimClock;
use vantage_runtime::onboard::LoopSettings;
use vantage_sim_bridge::wire::OwnedFrame;
use vantage_sim_bridge::wire::{FrameHeader, Pose, ServiceNames};

/// What an external evaluation measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExternalResult {
    pub agent: String,
    /// The service prefix the bridge served.
    pub prefix: String,
    pub seed: u64,
    pub steps: u32,
    /// Frames the loop consumed (the start frame and one per answered action).
    pub frames: u32,
    pub keyframes: usize,
    pub path_length_m: f32,
    pub collisions: u32,
    pub held_out_views: usize,
    /// Mean distance of the held-out views from the start in the floor plane, metres.
    pub held_out_mean_distance_m: f32,
    pub psnr_db: f32,
    pub ssim: f32,
    pub psnr_per_view_db: Vec<f32>,
    /// What a map with no Gaussians scores at the same views: the floor `psnr_db` is read
    /// against.
    pub empty_map_psnr_db: f32,
    pub seconds: f64,
}

/// Mean floor-plane distance of `poses` from `start`, metres.
fn mean_distance_m(poses: &[Pose], start: &Pose) -> f32 {
    let xz = |p: &Pose| glam::Vec2::new(p.translation_m[0], p.translation_m[2]);
    let d: f32 = poses.iter().map(|p| xz(p).distance(xz(start))).sum();
    d / poses.len().max(1) as f32
}

/// Runs one evaluation against the bridge serving `prefix` (lock-step).
pub fn evaluate_external(
    prefix: &str,
    run: &EvalRun,
    settings: &EvalSettings,
    timeouts: Timeouts,
) -> Result<ExternalResult, EvalError> {
    settings.validate()?;
    let t0 = Instant::now();
    let mut bridge = BridgeDriver::new(
        &ServiceNames::with_prefix(prefix),
        agent(run, settings)?,
        settings.reward.make_scorer()?,
        LoopSettings::lock_step(settings.width, settings.height),
        timeouts,
    )?;
    bridge.new_episode(run.seed)?;
    let mut fit = MapFit::new(settings.map, derive_seed(run.seed, &[0x004d_4150]));
    let mut clock = SimClock::default();
    let mut trajectory: Vec<Pose> = Vec::new();
    let mut keyframes: Vec<OwnedFrame> = Vec::new();
    let mut start_header: Option<FrameHeader> = None;
    let (mut collisions, mut frames) = (0u32, 0u32);
    // one frame per step: the episode's first, then the one answering the last action
    for _ in 0..=settings.steps {
        let before = keyframes.len();
        let out = bridge.tick(&clock, |frame, score| {
            start_header.get_or_insert(*frame.header);
            trajectory.push(frame.header.world_from_camera);
            if score.keyframe {
                keyframes.push(OwnedFrame::of(frame));
            }
        })?;
        collisions += out.collided as u32;
        frames += 1;
        for kf in &keyframes[before..] {
            fit.add(&kf.view(), &kf.header.world_from_camera);
        }
        clock.advance(TICK_NS);
    }
    let start = start_header.ok_or_else(|| EvalError::Invalid("no start frame".into()))?;
    let views = bridge.control.held_out_views(
        settings.held_out_poses,
        derive_seed(run.seed, &[0x4845_4c44]),
        &start.world_from_camera,
        settings.held_out_min_distance_m,
        timeouts.step,
    )?;
    let f = settings.map.downsample.max(1);
    let poses: Vec<Pose> = views.iter().map(|v| v.header.world_from_camera).collect();
    let truth = views
        .iter()
        .map(|v| super::fit::downsample_rgb(&v.rgb, settings.width, settings.height, f))
        .collect();
    let held_out = HeldOut {
        poses,
        truth,
        intrinsics: start.intrinsics,
        frame_size: (settings.width, settings.height),
        downsample: f,
    };
    fit.finish();
    let (scores, _renders): (ViewScores, _) = fit.score(&held_out);
    Ok(ExternalResult {
        agent: run.agent.label(),
        prefix: prefix.to_string(),
        seed: run.seed,
        steps: settings.steps,
        frames,
        keyframes: keyframes.len(),
        path_length_m: super::capture::path_length_m(&trajectory),
        collisions,
        held_out_views: held_out.poses.len(),
        held_out_mean_distance_m: mean_distance_m(&held_out.poses, &start.world_from_camera),
        psnr_db: scores.psnr_db,
        ssim: scores.ssim,
        psnr_per_view_db: scores.psnr_per_view_db,
        empty_map_psnr_db: held_out.empty_map_scores().psnr_db,
        seconds: t0.elapsed().as_secs_f64(),
    })
}
