//! An agent's capture: the onboard loop in lock-step with the embedded simulator for a
//! fixed number of steps, its keyframes (the loop's own SIFT keyframe selection, the same
//! for every agent) fed to the ground-truth-pose map as they come.

use super::fit::{HeldOut, MapFit};
use super::EvalError;
use glam::Vec3;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use vantage_runtime::agents::Policy;
use vantage_runtime::clock::{Clock, SimClock};
use vantage_runtime::config::RewardConfig;
use vantage_runtime::onboard::{LoopSettings, OnboardLoop};
use vantage_sim_bridge::server::{BridgeConfig, BridgeServer};
use vantage_sim_bridge::sim::{mark_visible, Simulator};
use vantage_sim_bridge::wire::OwnedFrame;
use vantage_sim_bridge::wire::{FrameView, Pose, ServiceNames};

/// The map's held-out PSNR while the capture runs (before the final iterations).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TracePoint {
    pub step: u32,
    pub keyframes: usize,
    pub psnr_db: f32,
}

pub struct Capture {
    pub start: Pose,
    /// The camera pose of every frame, in order.
    pub trajectory: Vec<Pose>,
    pub keyframes: Vec<OwnedFrame>,
    pub collisions: u32,
    /// Fraction of the scene's surface samples seen by the keyframes / by any frame.
    pub coverage_keyframes: f32,
    pub coverage_frames: f32,
    pub trace: Vec<TracePoint>,
}

impl Capture {
    pub fn path_length_m(&self) -> f32 {
        path_length_m(&self.trajectory)
    }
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
    /// Surface samples for coverage.
    pub surface: &'a [Vec3],
    /// Held-out PSNR of the map every this many steps (0 = only at the end).
    pub trace_every: u32,
}

/// Runs `policy` for `spec.steps` steps from the start pose of `spec.seed`, fitting the
/// map (when given) in lock-step. Returns the capture and the simulator.
pub fn capture(
    sim: Simulator,
    policy: Box<dyn Policy>,
    spec: &CaptureSpec,
    mut map: Option<(&mut MapFit, &HeldOut)>,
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
    let mut trace = Vec::new();
    let mut collisions = 0;
    for step in 0..=spec.steps {
        let before = keyframes.len();
        let out = lp.tick(&clock, |frame, score| {
            depth_m(frame, &mut depth);
            let pose = frame.header.world_from_camera;
            if !depth.is_empty() {
                mark_visible(spec.surface, &mut seen_any, &pose, &k, w, h, &depth);
                if score.keyframe {
                    mark_visible(spec.surface, &mut seen_kf, &pose, &k, w, h, &depth);
                }
            }
            trajectory.push(pose);
            if score.keyframe {
                keyframes.push(OwnedFrame::of(frame));
            }
        })?;
        collisions += out.collided as u32;
        if let Some((fit, held_out)) = map.as_mut() {
            for kf in &keyframes[before..] {
                fit.add(&kf.view(), &kf.header.world_from_camera);
            }
            let due = spec.trace_every > 0 && step > 0 && step % spec.trace_every == 0;
            if due && step < spec.steps {
                trace.push(TracePoint {
                    step,
                    keyframes: keyframes.len(),
                    psnr_db: fit.score(held_out).0.psnr_db,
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
        collisions,
        coverage_keyframes: frac(&seen_kf),
        coverage_frames: frac(&seen_any),
        trace,
    };
    lp.stop(&clock)?;
    drop(lp);
    Ok((capture, server.into_sim()))
}
