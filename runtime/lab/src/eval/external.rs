//! Evaluation against a simulator in another process — `vantage sim --mode lock-step` or the
//! Python bridge serving Habitat-Sim — over `ipc` and the control service: a new seeded
//! episode, the agent's capture through the real loop (each step waits for the frame that
//! answers its action), the keyframes fitted by the same per-step map budget, the same
//! trajectory hold-out, and scene views rendered by the bridge at seeded navigable poses
//! (the bridge draws them: the driver knows nothing of its free space), as
//! [`super::evaluate`] draws them from the embedded simulator.
//!
//! What differs from [`super::evaluate`], because the bridge shares no scene geometry: no
//! observed masks, no completion, no COLMAP condition, and no `coverage` agent.

use super::capture::is_held_out;
use super::fit::{MapFit, ViewScores, Views};
use super::{EvalAgent, EvalError, EvalRun, EvalSettings};
pub use crate::bridge_driver::Timeouts;
use crate::bridge_driver::{BridgeDriver, TICK_NS};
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
    /// Frames that went into the map (keyframes and every `map.frames_every`-th).
    pub keyframes: usize,
    pub path_length_m: f32,
    pub collisions: u32,
    /// At the capture's frames held out of mapping.
    pub trajectory: ViewScores,
    /// At the scene views the bridge drew (every pixel counts: no observed masks here).
    pub scene: ViewScores,
    /// Mean floor-plane distance of the scene views from the start, metres.
    pub scene_mean_distance_m: f32,
    /// What a map with no Gaussians scores at the same scene views: the floor the scene
    /// PSNR is read against.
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
    let policy = match &run.agent {
        EvalAgent::Coverage => {
            return Err(EvalError::Invalid(
                "the coverage agent needs the scene's free space: evaluate it on the embedded simulator".into(),
            ))
        }
        EvalAgent::Onboard { spec, greedy } => super::make_agent(
            spec,
            super::agent_seed(run),
            greedy.unwrap_or(settings.greedy),
        )?,
    };
    let mut bridge = BridgeDriver::new(
        &ServiceNames::with_prefix(prefix),
        policy,
        settings.reward.make_scorer()?,
        LoopSettings::lock_step(settings.width, settings.height),
        timeouts,
    )?;
    bridge.new_episode(run.seed)?;
    let mut fit = MapFit::new(settings.map, super::map_seed(run));
    let mut clock = SimClock::default();
    let mut trajectory: Vec<Pose> = Vec::new();
    let mut keyframes: Vec<OwnedFrame> = Vec::new();
    let mut held_out: Vec<OwnedFrame> = Vec::new();
    let mut start_header: Option<FrameHeader> = None;
    let (mut collisions, mut frames) = (0u32, 0u32);
    // one frame per step: the episode's first, then the one answering the last action
    for _ in 0..=settings.steps {
        let before = keyframes.len();
        let out = bridge.tick(&clock, |frame, score| {
            start_header.get_or_insert(*frame.header);
            let i = trajectory.len();
            let every = settings.map.frames_every as usize;
            trajectory.push(frame.header.world_from_camera);
            if is_held_out(i, settings.hold_out_every) {
                held_out.push(OwnedFrame::of(frame));
            } else if score.keyframe || (every > 0 && i.is_multiple_of(every)) {
                keyframes.push(OwnedFrame::of(frame));
            }
        })?;
        collisions += out.collided as u32;
        frames += 1;
        for kf in &keyframes[before..] {
            fit.add(&kf.view(), &kf.header.world_from_camera);
        }
        fit.step();
        clock.advance(TICK_NS);
    }
    let start = start_header.ok_or_else(|| EvalError::Invalid("no start frame".into()))?;
    let views = bridge.control.held_out_views(
        settings.scene_views,
        super::SCENE_VIEW_SEED,
        &start.world_from_camera,
        0.0,
        timeouts.step,
    )?;
    let f = settings.map.downsample.max(1);
    let as_views = |poses: Vec<Pose>, truth: Vec<Vec<u8>>| Views {
        poses,
        truth,
        observed: None,
        intrinsics: start.intrinsics,
        frame_size: (settings.width, settings.height),
        downsample: f,
    };
    let small = |rgb: &[u8]| super::fit::downsample_rgb(rgb, settings.width, settings.height, f);
    let scene = as_views(
        views.iter().map(|v| v.header.world_from_camera).collect(),
        views.iter().map(|v| small(&v.rgb)).collect(),
    );
    let hold = as_views(
        held_out
            .iter()
            .map(|v| v.header.world_from_camera)
            .collect(),
        held_out.iter().map(|v| small(v.view().rgb)).collect(),
    );
    fit.finish();
    let (trajectory_scores, _) = fit.score(&hold);
    let (scene_scores, _) = fit.score(&scene);
    Ok(ExternalResult {
        agent: run.agent.label(),
        prefix: prefix.to_string(),
        seed: run.seed,
        steps: settings.steps,
        frames,
        keyframes: keyframes.len(),
        path_length_m: super::capture::path_length_m(&trajectory),
        collisions,
        trajectory: trajectory_scores,
        scene_mean_distance_m: mean_distance_m(&scene.poses, &start.world_from_camera),
        empty_map_psnr_db: scene.empty_map_scores().psnr_db,
        scene: scene_scores,
        seconds: t0.elapsed().as_secs_f64(),
    })
}
