//! Evaluation (the protocol of `design.md`): an agent explores a scene through the real
//! loop in lock-step for a fixed number of steps; its keyframes train the 3DGS mapper for
//! a fixed number of iterations; the map is scored (PSNR, SSIM) against the simulator's
//! ground truth at held-out poses — once with the true keyframe poses (what a robot with
//! good odometry gives the mapper) and once with poses COLMAP estimates from the keyframes
//! alone, aligned to the truth by a similarity (the study's pipeline; unregistered
//! keyframes are lost).

pub mod align;
pub mod capture;
pub mod cli;
pub mod experiment;
pub mod export;
pub mod external;
pub mod fit;
pub mod report;
pub mod results;

use crate::episode::colmap::ColmapReward;
use crate::episode::schedule::{CapturedFrame, EpisodeCapture};
use crate::seeds::derive_seed;
use capture::{Capture, CaptureSpec, TracePoint};
use fit::{HeldOut, MapBudget, MapFit, ViewScores};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;
use vantage_runtime::agents::learned::Choice;
use vantage_runtime::agents::{AgentOptions, Policy};
use vantage_runtime::config::{ConfigError, RewardConfig};
use vantage_sim_bridge::sim::render::Gpu;
use vantage_sim_bridge::sim::{sample_surface, SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::{OwnedFrame, Pose};

pub(crate) use crate::error::io;
/// Evaluation's errors are the offline commands' one error.
pub use crate::error::LabError as EvalError;

pub use vantage_runtime::agents::AgentSpec;

/// The evaluation's agent: seeded per run, greedy or sampling, default frontier settings.
pub fn make_agent(
    agent: &AgentSpec,
    seed: u64,
    greedy: bool,
) -> Result<Box<dyn Policy>, EvalError> {
    Ok(agent.make(&AgentOptions {
        seed,
        choice: Choice::greedy_if(greedy),
        ..AgentOptions::default()
    })?)
}

/// Budgets and settings of one evaluation, the same for every agent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalSettings {
    /// Simulator frame size.
    pub width: u32,
    pub height: u32,
    /// Control steps the agent gets.
    pub steps: u32,
    /// Learned agents take their most likely action instead of sampling (seeded).
    pub greedy: bool,
    pub map: MapBudget,
    pub held_out_poses: usize,
    /// Held-out poses are at least this far from the start (relaxed in small scenes).
    pub held_out_min_distance_m: f32,
    /// Surface samples for coverage.
    pub coverage_points: usize,
    /// Run the COLMAP pose condition (needs the `colmap` binary).
    pub colmap: bool,
    /// The map's held-out PSNR is also taken every this many steps (0 = off).
    pub trace_every: u32,
    /// The loop's per-step scoring, whose keyframe selection decides what the map gets.
    pub reward: RewardConfig,
}

impl Default for EvalSettings {
    fn default() -> Self {
        EvalSettings {
            width: 128,
            height: 128,
            steps: 128,
            greedy: false,
            map: MapBudget::default(),
            held_out_poses: 8,
            held_out_min_distance_m: 1.0,
            coverage_points: 20_000,
            colmap: true,
            trace_every: 32,
            reward: RewardConfig::default(),
        }
    }
}

impl vantage_runtime::layered::Settings for EvalSettings {
    fn moved() -> Vec<(String, String)> {
        vantage_runtime::config::moved_reward_keys("")
    }
}

impl EvalSettings {
    /// Defaults < `file` < `overrides`.
    pub fn load(file: Option<&Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        Ok(vantage_runtime::layered::load(None, file, overrides)?.config)
    }

    pub fn validate(&self) -> Result<(), EvalError> {
        let bad = |m: String| Err(EvalError::Invalid(m));
        let f = self.map.downsample.max(1);
        if self.width == 0
            || self.height == 0
            || !self.width.is_multiple_of(f)
            || !self.height.is_multiple_of(f)
        {
            return bad(format!(
                "frame size {}×{} must be positive and divisible by map.downsample = {f}",
                self.width, self.height
            ));
        }
        if self.steps == 0 {
            return bad("steps must be at least 1".into());
        }
        if self.held_out_poses == 0 {
            return bad("held_out_poses must be at least 1".into());
        }
        if self.map.capacity == 0 {
            return bad("map.capacity must be at least 1".into());
        }
        self.reward
            .validate(true)
            .map_err(|e| EvalError::Invalid(e.to_string()))?;
        Ok(())
    }
}

/// One pose condition's map, scored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConditionResult {
    pub psnr_db: f32,
    pub ssim: f32,
    pub psnr_per_view_db: Vec<f32>,
    pub ssim_per_view: Vec<f32>,
    /// Mean PSNR at (up to 4, evenly spaced) of the keyframes it was fitted to, against
    /// their own images: how well the map explains what it saw (0 without keyframes).
    pub keyframe_views_psnr_db: f32,
    /// Keyframes the map was fitted to.
    pub keyframes: usize,
    pub iterations: u32,
    pub gaussians: usize,
}

impl ConditionResult {
    fn of(scores: ViewScores, fit: &mut MapFit) -> Self {
        ConditionResult {
            keyframe_views_psnr_db: fit.keyframe_views_psnr_db(4),
            psnr_db: scores.psnr_db,
            ssim: scores.ssim,
            psnr_per_view_db: scores.psnr_per_view_db,
            ssim_per_view: scores.ssim_per_view,
            keyframes: fit.mapper.keyframes.len(),
            iterations: fit.iterations_used(),
            gaussians: fit.mapper.gaussians.len(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ColmapResult {
    pub registered: usize,
    /// Registered / keyframes (0 without keyframes).
    pub registration_rate: f32,
    /// Mean error of the aligned COLMAP poses against the truth.
    pub centre_error_m: f32,
    pub rotation_error_deg: f32,
    pub map: ConditionResult,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    pub capture_s: f64,
    pub map_s: f64,
    pub colmap_s: f64,
}

/// One agent on one scene from one start seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    pub agent: String,
    pub scene: String,
    pub seed: u64,
    pub steps: u32,
    pub keyframes: usize,
    /// Fraction of the scene's surface samples seen in a keyframe / in any frame.
    pub coverage: f32,
    pub coverage_all_frames: f32,
    pub path_length_m: f32,
    pub collisions: u32,
    pub ground_truth: ConditionResult,
    pub colmap: Option<ColmapResult>,
    /// The ground-truth-pose map's held-out PSNR during the capture, then at the end.
    pub trace: Vec<TracePoint>,
    pub seconds: Timings,
}

/// One evaluation's inputs.
#[derive(Debug, Clone)]
pub struct EvalRun {
    pub agent: AgentSpec,
    pub scene: SceneSource,
    pub seed: u64,
}

/// What [`evaluate`] leaves for a report: the result and the pictures' sources.
pub struct Evaluated {
    pub result: EvalResult,
    pub capture: Capture,
    pub held_out: HeldOut,
    pub renders_gt: Vec<Vec<u8>>,
    pub renders_colmap: Option<Vec<Vec<u8>>>,
    /// The map fitted with ground-truth poses, as a 3DGS `.ply` (`map.ply` in the report).
    pub map_ply: Vec<u8>,
    pub sim: Simulator,
}

/// The scene's held-out views for a start seed: the same for every agent.
pub fn held_out_views(
    sim: &Simulator,
    settings: &EvalSettings,
    seed: u64,
) -> Result<HeldOut, EvalError> {
    let start = sim.pose().translation();
    let poses = sim.held_out_poses(
        settings.held_out_poses,
        derive_seed(seed, &[0x4845_4c44]),
        glam::Vec2::new(start.x, start.z),
        settings.held_out_min_distance_m,
    );
    let f = settings.map.downsample.max(1);
    let truth = poses
        .iter()
        .map(|p| {
            sim.render_at(p)
                .map(|o| fit::downsample_rgb(&o.rgb, settings.width, settings.height, f))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(HeldOut {
        poses,
        truth,
        intrinsics: sim.config.intrinsics(),
        frame_size: (settings.width, settings.height),
        downsample: f,
    })
}

/// The run's simulator at the settings' frame size.
fn simulator(
    gpu: Arc<Gpu>,
    run: &EvalRun,
    settings: &EvalSettings,
) -> Result<Simulator, EvalError> {
    Ok(Simulator::with_gpu(
        gpu,
        &run.scene,
        SimConfig::sized(settings.width, settings.height),
        run.seed,
    )?)
}

/// The run's agent, its sampling seeded from the start seed (so an export captures exactly
/// what the evaluation of the same run saw).
pub(crate) fn agent(run: &EvalRun, settings: &EvalSettings) -> Result<Box<dyn Policy>, EvalError> {
    make_agent(
        &run.agent,
        derive_seed(run.seed, &[0x4147_454e]),
        settings.greedy,
    )
}

/// Runs one evaluation; `colmap_workspace` keeps COLMAP's files there (else a temp dir).
pub fn evaluate(
    gpu: Arc<Gpu>,
    run: &EvalRun,
    settings: &EvalSettings,
    colmap_workspace: Option<&Path>,
) -> Result<Evaluated, EvalError> {
    settings.validate()?;
    let mut sim = simulator(gpu, run, settings)?;
    // the start pose `new_episode` will give, for the held-out poses
    sim.reset(run.seed);
    let held_out = held_out_views(&sim, settings, run.seed)?;
    let surface = sample_surface(&sim.scene, settings.coverage_points, 0);
    let policy = agent(run, settings)?;
    let map_seed = derive_seed(run.seed, &[0x004d_4150]);
    let mut fit = MapFit::new(settings.map, map_seed);
    let t0 = std::time::Instant::now();
    let (capture, sim) = capture::capture(
        sim,
        policy,
        &CaptureSpec {
            steps: settings.steps,
            seed: run.seed,
            reward: &settings.reward,
            surface: &surface,
            trace_every: settings.trace_every,
        },
        Some((&mut fit, &held_out)),
    )?;
    let capture_s = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    fit.finish();
    let (scores, renders_gt) = fit.score(&held_out);
    let ground_truth = ConditionResult::of(scores, &mut fit);
    let map_ply = vantage_recon::ply::write(&fit.mapper.gaussians);
    let map_s = t1.elapsed().as_secs_f64();
    let mut trace = capture.trace.clone();
    trace.push(TracePoint {
        step: settings.steps,
        keyframes: capture.keyframes.len(),
        psnr_db: ground_truth.psnr_db,
    });
    let t2 = std::time::Instant::now();
    let (colmap, renders_colmap) = if settings.colmap {
        let (r, renders) = colmap_condition(
            &capture,
            &sim,
            settings,
            map_seed,
            &held_out,
            colmap_workspace,
        )?;
        (Some(r), Some(renders))
    } else {
        (None, None)
    };
    let colmap_s = t2.elapsed().as_secs_f64();
    let result = EvalResult {
        agent: run.agent.label(),
        scene: run.scene.to_string(),
        seed: run.seed,
        steps: settings.steps,
        keyframes: capture.keyframes.len(),
        coverage: capture.coverage_keyframes,
        coverage_all_frames: capture.coverage_frames,
        path_length_m: capture.path_length_m(),
        collisions: capture.collisions,
        ground_truth,
        colmap,
        trace,
        seconds: Timings {
            capture_s,
            map_s,
            colmap_s,
        },
    };
    Ok(Evaluated {
        result,
        capture,
        held_out,
        renders_gt,
        renders_colmap,
        map_ply,
        sim,
    })
}

/// COLMAP on the keyframes alone; its model aligned to the truth; the registered
/// keyframes (at their aligned poses) fitted under the same budget.
fn colmap_condition(
    capture: &Capture,
    sim: &Simulator,
    settings: &EvalSettings,
    map_seed: u64,
    held_out: &HeldOut,
    workspace: Option<&Path>,
) -> Result<(ColmapResult, Vec<Vec<u8>>), EvalError> {
    let episode = EpisodeCapture {
        width: settings.width,
        height: settings.height,
        intrinsics: sim.config.intrinsics(),
        frames: capture
            .keyframes
            .iter()
            .map(|f| CapturedFrame {
                rgb: f.view().rgb.to_vec(),
                world_from_camera: f.header.world_from_camera,
            })
            .collect(),
    };
    let colmap = ColmapReward::default();
    let registered = if episode.frames.is_empty() {
        Vec::new()
    } else {
        match workspace {
            Some(dir) => {
                std::fs::create_dir_all(dir).map_err(io(dir))?;
                colmap.reconstruct(&episode, dir)?
            }
            None => {
                let tmp = tempfile::tempdir().map_err(io(Path::new("(temp dir)")))?;
                colmap.reconstruct(&episode, tmp.path())?
            }
        }
    };
    let model: Vec<Pose> = registered.iter().map(|r| r.model_from_camera).collect();
    let truth: Vec<Pose> = registered
        .iter()
        .map(|r| capture.keyframes[r.index].header.world_from_camera)
        .collect();
    let aligned: Vec<Pose> = match align::align(&model, &truth) {
        Some(s) => model.iter().map(|m| s.apply_pose(m)).collect(),
        None => Vec::new(),
    };
    let (centre_error_m, rotation_error_deg) = align::pose_errors(&aligned, &truth);
    let mut fit = MapFit::new(settings.map, map_seed);
    for (r, pose) in registered.iter().zip(&aligned) {
        fit.add(&capture.keyframes[r.index].view(), pose);
    }
    fit.finish();
    let (scores, renders) = fit.score(held_out);
    let n = capture.keyframes.len();
    Ok((
        ColmapResult {
            registered: registered.len(),
            registration_rate: if n == 0 {
                0.0
            } else {
                registered.len() as f32 / n as f32
            },
            centre_error_m,
            rotation_error_deg,
            map: ConditionResult::of(scores, &mut fit),
        },
        renders,
    ))
}

/// The capture alone (no map): its keyframes, for exports.
pub fn capture_keyframes(
    run: &EvalRun,
    settings: &EvalSettings,
) -> Result<Vec<OwnedFrame>, EvalError> {
    settings.validate()?;
    let gpu = Arc::new(Gpu::new()?);
    let (capture, _) = capture::capture(
        simulator(gpu, run, settings)?,
        agent(run, settings)?,
        &CaptureSpec {
            steps: settings.steps,
            seed: run.seed,
            reward: &settings.reward,
            surface: &[],
            trace_every: 0,
        },
        None,
    )?;
    Ok(capture.keyframes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_file_equals_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/eval.toml");
        let file = EvalSettings::load(Some(&path), &[]).unwrap();
        assert_eq!(file, EvalSettings::default());
        file.validate().unwrap();
        let e = EvalSettings::load(None, &["map.iteration=5".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("did you mean `map.iterations`"), "{e}");
        let e = EvalSettings::load(None, &["reward.kind=novelty".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("reward.mix"), "{e}");
    }
}
