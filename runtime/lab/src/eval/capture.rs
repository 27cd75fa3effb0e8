//! An agent's capture: the onboard loop in lock-step with the embedded simulator for a
//! fixed number of steps, its keyframes (the loop's own SIFT keyframe selection, the same
//! for every agent) fed to the ground-truth-pose map as they come, the mapper's per-step
//! budget spent after each step. Every `hold_out_every`-th frame is kept out of the map
//! (even when the loop picked it as a keyframe) for the trajectory hold-out score.

use super::fit::{MapFit, Views};
use super::EvalError;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use vantage_runtime::agents::Policy;
use vantage_runtime::clock::{Clock, SimClock};
use vantage_runtime::config::RewardConfig;
use vantage_runtime::onboard::{LoopSettings, OnboardLoop};
use vantage_sim_bridge::server::{BridgeConfig, BridgeServer};
use vantage_sim_bridge::sim::{mark_visible, Simulator, SurfacePoint, ViewLimits};
use vantage_sim_bridge::wire::OwnedFrame;
use vantage_sim_bridge::wire::{FrameView, Pose, ServiceNames};

/// The ground-truth map's scene-view PSNR (all pixels) while the capture runs, before the
/// final refinement; the evaluation appends the final score at `steps`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TracePoint {
    pub step: u32,
    /// Keyframes in the map so far.
    pub keyframes: usize,
    pub scene_psnr_db: f32,
}

pub struct Capture {
    pub start: Pose,
    /// The camera pose of every frame (frame i after i steps), in order.
    pub trajectory: Vec<Pose>,
    /// Every keyframe the loop selected, and the frame index of each.
    pub keyframes: Vec<OwnedFrame>,
    pub keyframe_frames: Vec<usize>,
    /// The frames that went into the map — the loop's keyframes and every
    /// `map_every`-th frame, less the held-out ones — and their indices.
    pub mapped: Vec<OwnedFrame>,
    pub mapped_frames: Vec<usize>,
    /// The frames held out of mapping (every `hold_out_every`-th), and their indices.
    pub held_out: Vec<OwnedFrame>,
    pub held_out_frames: Vec<usize>,
    /// The frames whose step was blocked (the pose where the body stopped), in order.
    pub collision_frames: Vec<usize>,
    /// Share of the scene's surface samples seen within the view limits by the mapped
    /// frames / by any frame.
    pub completion_keyframes: f32,
    pub completion_frames: f32,
    pub trace: Vec<TracePoint>,
}

impl Capture {
    pub fn path_length_m(&self) -> f32 {
        path_length_m(&self.trajectory)
    }

    pub fn collisions(&self) -> u32 {
        self.collision_frames.len() as u32
    }

    /// The frames that went into the map, with their indices.
    pub fn mapped_with_index(&self) -> impl Iterator<Item = (usize, &OwnedFrame)> {
        self.mapped_frames.iter().copied().zip(&self.mapped)
    }
}

/// Whether frame `i` is held out of mapping: frames `every − 1`, `2·every − 1`, … (none
/// when `every` is 0), so the first frame, which starts the map, is never held out.
pub fn is_held_out(i: usize, every: u32) -> bool {
    every > 0 && i % every as usize == every as usize - 1
}

/// Metres travelled along a trajectory of camera poses.
pub fn path_length_m(trajectory: &[Pose]) -> f32 {
    trajectory
        .windows(2)
        .map(|w| w[0].translation().distance(w[1].translation()))
        .sum()
}

fn depth_m(frame: &FrameView, out: &mut Vec<f32>) {
    out.clear();
    if let Some(d) = frame.depth_mm {
        out.extend(d.iter().map(|&mm| mm as f32 / 1000.0));
    }
}

/// What a capture needs besides the agent.
pub struct CaptureSpec<'a> {
    pub steps: u32,
    pub seed: u64,
    pub reward: &'a RewardConfig,
    /// Surface samples for completion, and how a frame must see one for it to count.
    pub surface: &'a [SurfacePoint],
    pub limits: ViewLimits,
    /// Every this many-th frame is held out of mapping (0: none).
    pub hold_out_every: u32,
    /// Besides the loop's keyframes, every this many-th frame goes into the map (0: the
    /// keyframes alone).
    pub map_every: u32,
    /// Scene-view PSNR of the map every this many steps (0 = only at the end).
    pub trace_every: u32,
}

/// Runs `policy` for `spec.steps` steps from the start pose of `spec.seed`, fitting the
/// map (when given) in lock-step. Returns the capture and the simulator.
pub fn capture(
    sim: Simulator,
    policy: Box<dyn Policy>,
    spec: &CaptureSpec,
    mut map: Option<(&mut MapFit, &Views)>,
) -> Result<(Capture, Simulator), EvalError> {
    let (w, h) = (sim.config.width, sim.config.height);
    let k = sim.config.intrinsics();
    let names = ServiceNames::with_prefix(&crate::seeds::unique_prefix("eval"));
    let mut server =
        BridgeServer::<local::Service>::new(sim, BridgeConfig::lock_step(names.clone()))?;
    let mut lp = OnboardLoop::<local::Service>::new(
        &names,
        policy,
        spec.reward.make_scorer()?,
        LoopSettings::lock_step(w, h),
    )?;
    lp.start_lock_step()?;
    let mut clock = SimClock::default();
    server.new_episode(None, spec.seed, clock.now_ns())?;
    let start = server.sim.pose();
    let mut seen_kf = vec![false; spec.surface.len()];
    let mut seen_any = vec![false; spec.surface.len()];
    let mut depth = Vec::new();
    let mut trajectory = Vec::with_capacity(spec.steps as usize + 1);
    let mut keyframes: Vec<OwnedFrame> = Vec::new();
    let mut keyframe_frames = Vec::new();
    let (mut mapped, mut mapped_frames) = (Vec::new(), Vec::new());
    let (mut held_out, mut held_out_frames) = (Vec::new(), Vec::new());
    let mut trace = Vec::new();
    let mut collision_frames = Vec::new();
    for step in 0..=spec.steps {
        let before = mapped.len();
        let out = lp.tick(&clock, |frame, score| {
            let i = trajectory.len();
            let hold = is_held_out(i, spec.hold_out_every);
            depth_m(frame, &mut depth);
            let pose = frame.header.world_from_camera;
            if !depth.is_empty() {
                let l = &spec.limits;
                mark_visible(spec.surface, &mut seen_any, &pose, &k, w, h, &depth, l);
            }
            let to_map = !hold
                && (score.keyframe
                    || (spec.map_every > 0 && i.is_multiple_of(spec.map_every as usize)));
            if to_map && !depth.is_empty() {
                let l = &spec.limits;
                mark_visible(spec.surface, &mut seen_kf, &pose, &k, w, h, &depth, l);
            }
            trajectory.push(pose);
            if score.keyframe {
                keyframes.push(OwnedFrame::of(frame));
                keyframe_frames.push(i);
            }
            if to_map {
                mapped.push(OwnedFrame::of(frame));
                mapped_frames.push(i);
            }
            if hold {
                held_out.push(OwnedFrame::of(frame));
                held_out_frames.push(i);
            }
        })?;
        if tracing::enabled!(tracing::Level::TRACE) {
            if let (Some(action), Some(pose)) = (out.action, trajectory.last()) {
                // OpenCV axes: the camera looks along +z
                let f = pose.rotation() * glam::Vec3::Z;
                let at = pose.translation_m;
                tracing::trace!(step, ?at, forward = ?(f.x, f.z), ?action, "step");
            }
        }
        if out.collided {
            let frame = trajectory.len().saturating_sub(1);
            let t = trajectory.last().map(|p| p.translation_m);
            tracing::debug!(step, frame, at = ?t, "collision");
            collision_frames.push(frame);
        }
        if let Some((fit, views)) = map.as_mut() {
            for f in &mapped[before..] {
                fit.add(&f.view(), &f.header.world_from_camera);
            }
            fit.step();
            let due = spec.trace_every > 0 && step > 0 && step % spec.trace_every == 0;
            if due && step < spec.steps {
                trace.push(TracePoint {
                    step,
                    keyframes: fit.mapper.keyframes.len(),
                    scene_psnr_db: fit.score(views).0.psnr_db,
                });
            }
        }
        if step < spec.steps {
            server.step_lock_step(clock.now_ns())?;
            clock.advance(100_000_000);
        }
    }
    let frac = |s: &[bool]| s.iter().filter(|&&b| b).count() as f32 / s.len().max(1) as f32;
    let capture = Capture {
        start,
        trajectory,
        keyframes,
        keyframe_frames,
        mapped,
        mapped_frames,
        held_out,
        held_out_frames,
        collision_frames,
        completion_keyframes: frac(&seen_kf),
        completion_frames: frac(&seen_any),
        trace,
    };
    lp.stop(&clock)?;
    drop(lp);
    Ok((capture, server.into_sim()))
}

#[cfg(test)]
mod tests {
    use super::is_held_out;

    #[test]
    fn every_eighth_frame_is_held_out_and_never_the_first() {
        let held: Vec<usize> = (0..33).filter(|&i| is_held_out(i, 8)).collect();
        assert_eq!(held, vec![7, 15, 23, 31]);
        assert!(!(0..100).any(|i| is_held_out(i, 0)), "0: nothing held out");
    }
}
