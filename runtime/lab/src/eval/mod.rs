//! Evaluation v2 (the protocol of `docs/design.md`): an agent explores a scene through the
//! real loop in lock-step for a fixed number of steps; its keyframes train the 3DGS mapper
//! (with every 4th frame) with a fixed budget per control step and a fixed final
//! refinement; the map is scored three ways — at the frames of its own capture held out of mapping (trajectory
//! hold-out), at seeded scene views that are the same for every agent (over all pixels,
//! and over the pixels a keyframe observed), and by completion (the share of the scene's
//! surface its keyframes saw within distance and angle limits). Pose conditions: the
//! true keyframe poses, and poses COLMAP estimates by sequential matching over the
//! capture's frames re-rendered at a higher resolution, aligned to the truth by a
//! similarity (unregistered keyframes are lost).

pub mod align;
pub mod capture;
pub mod cli;
pub mod coverage;
pub mod experiment;
pub mod export;
pub mod external;
pub mod fit;
pub mod observed;
pub mod record;
pub mod report;
pub mod results;

use crate::episode::colmap::ColmapReward;
use crate::episode::reward::{CapturedFrame, EpisodeCapture};
use crate::seeds::derive_seed;
use capture::{Capture, CaptureSpec, TracePoint};
use fit::{MapBudget, MapFit, ViewScores, Views};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;
use vantage_runtime::agents::learned::Choice;
use vantage_runtime::agents::{AgentOptions, Policy};
use vantage_runtime::config::{ConfigError, RewardConfig};
use vantage_sim_bridge::sim::render::Gpu;
use vantage_sim_bridge::sim::{
    sample_surface, Observation, SceneSource, SimConfig, Simulator, ViewLimits,
};
use vantage_sim_bridge::wire::{OwnedFrame, Pose};

pub(crate) use crate::error::io;
/// Evaluation's errors are the offline commands' one error.
pub use crate::error::LabError as EvalError;

pub use vantage_runtime::agents::AgentSpec;

/// The protocol version written in every result (1: the retired fixed-total protocol).
pub const PROTOCOL: u32 = 2;

/// Scene views are drawn with this seed, so every agent and start seed meets the same ones.
const SCENE_VIEW_SEED: u64 = 0x5343_454e_4556_4945;

/// An onboard agent, seeded per run, greedy or sampling, default frontier settings.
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

/// Who explores in an evaluation: an onboard agent (a learned one greedy or sampling, by
/// the settings or by an `@greedy` / `@sampled` suffix), or the privileged upper bound
/// `coverage` that knows the scene's free space.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EvalAgent {
    Onboard {
        spec: AgentSpec,
        /// Overrides the settings' `greedy` for a learned agent.
        greedy: Option<bool>,
    },
    Coverage,
}

impl std::str::FromStr for EvalAgent {
    type Err = EvalError;
    fn from_str(s: &str) -> Result<Self, EvalError> {
        if s == "coverage" {
            return Ok(EvalAgent::Coverage);
        }
        let (name, greedy) = match s.rsplit_once('@') {
            Some((n, "greedy")) => (n, Some(true)),
            Some((n, "sampled")) => (n, Some(false)),
            Some((_, other)) => {
                return Err(EvalError::Invalid(format!(
                    "agent {s:?}: unknown suffix @{other} (use @greedy or @sampled)"
                )))
            }
            None => (s, None),
        };
        let spec: AgentSpec = name.parse()?;
        if greedy.is_some() && !matches!(spec, AgentSpec::Learned(_)) {
            return Err(EvalError::Invalid(format!(
                "agent {s:?}: @greedy and @sampled apply to learned checkpoints only"
            )));
        }
        Ok(EvalAgent::Onboard { spec, greedy })
    }
}

impl EvalAgent {
    /// A short name for tables: `coverage`, the kind, or the checkpoint's folder name
    /// (with its suffix).
    pub fn label(&self) -> String {
        match self {
            EvalAgent::Coverage => "coverage".into(),
            EvalAgent::Onboard { spec, greedy } => match greedy {
                None => spec.label(),
                Some(true) => format!("{}@greedy", spec.label()),
                Some(false) => format!("{}@sampled", spec.label()),
            },
        }
    }

    /// A learned agent's weights checksum (its checkpoint's `weights_fnv1a64`, the file
    /// checked against it); None for the others. Rows carry it, so a result measured with
    /// weights since retrained is never taken for the current policy's.
    pub fn weights(&self) -> Result<Option<String>, EvalError> {
        Ok(match self {
            EvalAgent::Onboard {
                spec: AgentSpec::Learned(path),
                ..
            } => Some(vantage_policy::checkpoint::load(path)?.0.weights_fnv1a64),
            _ => None,
        })
    }

    /// The policy for one run on `sim`'s scene, its sampling seeded by `seed`.
    pub fn make(
        &self,
        sim: &Simulator,
        seed: u64,
        greedy: bool,
    ) -> Result<Box<dyn Policy>, EvalError> {
        Ok(match self {
            EvalAgent::Coverage => Box::new(coverage::CoveragePolicy::new(
                &sim.free,
                &sim.config.agent,
                coverage::CoverageConfig::default(),
            )),
            EvalAgent::Onboard { spec, greedy: g } => make_agent(spec, seed, g.unwrap_or(greedy))?,
        })
    }
}

/// The COLMAP pose condition's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ColmapSettings {
    /// Run it (needs the `colmap` binary).
    pub run: bool,
    /// The capture's frames are re-rendered at this width (height in proportion) for COLMAP.
    pub width: u32,
    /// At most this many frames: every mapped frame, the rest evenly spaced.
    pub max_frames: usize,
}

impl Default for ColmapSettings {
    fn default() -> Self {
        ColmapSettings {
            run: true,
            width: 256,
            max_frames: 200,
        }
    }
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
    /// Every this many-th frame of the capture is held out of mapping and scored.
    pub hold_out_every: u32,
    /// Seeded navigable views per scene, the same for every agent and start seed.
    pub scene_views: usize,
    /// Surface samples for completion.
    pub coverage_points: usize,
    /// How near and square-on a frame must see a surface sample for completion.
    pub completion: ViewLimits,
    pub colmap: ColmapSettings,
    /// The map's scene-view PSNR is also taken every this many steps (0 = off).
    pub trace_every: u32,
    /// The loop's per-step scoring, whose keyframe selection decides what the map gets.
    pub reward: RewardConfig,
}

impl Default for EvalSettings {
    fn default() -> Self {
        EvalSettings {
            width: 128,
            height: 128,
            steps: 512,
            greedy: false,
            map: MapBudget::default(),
            hold_out_every: 8,
            scene_views: 32,
            coverage_points: 20_000,
            completion: ViewLimits {
                max_distance_m: 3.0,
                max_angle_deg: 75.0,
            },
            colmap: ColmapSettings::default(),
            trace_every: 64,
            reward: RewardConfig::default(),
        }
    }
}

impl vantage_runtime::layered::Settings for EvalSettings {
    fn moved() -> Vec<(String, String)> {
        let mut m = vantage_runtime::config::moved_reward_keys("");
        m.extend(moved_v1_keys(""));
        m
    }
}

/// Keys of the retired protocol and what replaced them.
pub(crate) fn moved_v1_keys(prefix: &str) -> Vec<(String, String)> {
    [
        ("held_out_poses", "scene_views (drawn over the whole scene)"),
        (
            "held_out_min_distance_m",
            "scene_views (drawn over the whole scene, no distance from the start)",
        ),
        (
            "map.iterations",
            "map.iterations_per_step and map.final_iterations",
        ),
        (
            "map.iterations_per_keyframe",
            "map.iterations_per_step (a budget per control step)",
        ),
    ]
    .iter()
    .map(|(o, n)| (format!("{prefix}{o}"), format!("{prefix}{n}")))
    .collect()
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
        if self.scene_views == 0 {
            return bad("scene_views must be at least 1".into());
        }
        if self.map.capacity == 0 {
            return bad("map.capacity must be at least 1".into());
        }
        if self.hold_out_every == 1 {
            return bad(
                "hold_out_every = 1 would hold out every frame; use 0 (none) or ≥ 2".into(),
            );
        }
        if self.colmap.run && (self.colmap.width < 16 || self.colmap.max_frames < 2) {
            return bad(format!(
                "colmap.width {} and colmap.max_frames {} must be at least 16 and 2",
                self.colmap.width, self.colmap.max_frames
            ));
        }
        self.reward
            .validate(true)
            .map_err(|e| EvalError::Invalid(e.to_string()))?;
        Ok(())
    }
}

/// One pose condition's map, scored three ways.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConditionResult {
    /// At the capture's frames held out of mapping.
    pub trajectory: ViewScores,
    /// At the scene views, with each view's observed share and observed-pixel PSNR.
    pub scene: ViewScores,
    /// Mean PSNR at (up to 4, evenly spaced) of the frames it was fitted to, against their
    /// own images: how well the map explains what it saw (0 without frames).
    pub keyframe_views_psnr_db: f32,
    /// Frames the map was fitted to.
    pub keyframes: usize,
    pub iterations: u32,
    pub gaussians: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ColmapResult {
    /// Frames given to COLMAP (the mapped frames first, then evenly spaced others).
    pub frames: usize,
    pub registered: usize,
    /// Registered / frames (0 without frames).
    pub registration_rate: f32,
    /// Mapped frames registered (the ones its map gets).
    pub mapped_registered: usize,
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
    /// [`PROTOCOL`]: rows of another protocol are not mixed in.
    pub protocol: u32,
    pub agent: String,
    /// A learned agent's [`EvalAgent::weights`]; absent for the others.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_weights: Option<String>,
    pub scene: String,
    pub seed: u64,
    pub steps: u32,
    /// Keyframes the loop selected.
    pub keyframes: usize,
    /// Frames that went into the map: the keyframes and every `map.frames_every`-th frame,
    /// less the held-out ones.
    pub frames_mapped: usize,
    /// Share of the scene's surface samples the mapped frames / any frame saw within the
    /// settings' `completion` limits.
    pub completion: f32,
    pub completion_all_frames: f32,
    pub path_length_m: f32,
    pub collisions: u32,
    pub ground_truth: ConditionResult,
    pub colmap: Option<ColmapResult>,
    /// The ground-truth-pose map's scene-view PSNR during the capture, then at the end.
    pub trace: Vec<TracePoint>,
    pub seconds: Timings,
}

/// One evaluation's inputs.
#[derive(Debug, Clone)]
pub struct EvalRun {
    pub agent: EvalAgent,
    pub scene: SceneSource,
    pub seed: u64,
}

/// A condition's renders, for the report.
pub struct Renders {
    pub trajectory: Vec<Vec<u8>>,
    pub scene: Vec<Vec<u8>>,
    /// The scene views' observed masks this condition was scored with.
    pub observed: Vec<Vec<bool>>,
}

/// What [`evaluate`] leaves for a report: the result and the pictures' sources.
pub struct Evaluated {
    pub result: EvalResult,
    pub capture: Capture,
    pub trajectory_views: Views,
    pub scene_views: Views,
    pub renders_gt: Renders,
    pub renders_colmap: Option<Renders>,
    /// The map fitted with ground-truth poses, as a 3DGS `.ply` (`map.ply` in the report).
    pub map_ply: Vec<u8>,
    pub sim: Simulator,
}

/// The scene's views: seeded navigable poses over all its free space, the same for every
/// agent and start seed; the truth at the map's size, and the full-size observations the
/// observed masks are computed from.
pub fn scene_views(
    sim: &Simulator,
    settings: &EvalSettings,
) -> Result<(Views, Vec<Observation>), EvalError> {
    let poses = sim.held_out_poses(settings.scene_views, SCENE_VIEW_SEED, glam::Vec2::ZERO, 0.0);
    let f = settings.map.downsample.max(1);
    let full = poses
        .iter()
        .map(|p| sim.render_at(p))
        .collect::<Result<Vec<_>, _>>()?;
    let truth = full
        .iter()
        .map(|o| fit::downsample_rgb(&o.rgb, settings.width, settings.height, f))
        .collect();
    Ok((
        Views {
            poses,
            truth,
            observed: None,
            intrinsics: sim.config.intrinsics(),
            frame_size: (settings.width, settings.height),
            downsample: f,
        },
        full,
    ))
}

/// The capture's held-out frames as views.
fn trajectory_views(capture: &Capture, sim: &Simulator, settings: &EvalSettings) -> Views {
    let f = settings.map.downsample.max(1);
    Views {
        poses: capture
            .held_out
            .iter()
            .map(|o| o.header.world_from_camera)
            .collect(),
        truth: capture
            .held_out
            .iter()
            .map(|o| fit::downsample_rgb(o.view().rgb, settings.width, settings.height, f))
            .collect(),
        observed: None,
        intrinsics: sim.config.intrinsics(),
        frame_size: (settings.width, settings.height),
        downsample: f,
    }
}

/// A mapped frame as an observation (true pose, depth in metres) for the observed masks;
/// None without depth (such a frame cannot say which surface it saw).
fn observation(frame: &OwnedFrame) -> Option<Observation> {
    let v = frame.view();
    Some(Observation {
        world_from_camera: frame.header.world_from_camera,
        rgb: v.rgb.to_vec(),
        depth_m: v.depth_mm?.iter().map(|&mm| mm as f32 / 1000.0).collect(),
    })
}

/// Per scene view, the map-size pixels whose surface one of the mapped frames saw.
fn observed_masks(full: &[Observation], frames: &[Observation], views: &Views) -> Vec<Vec<bool>> {
    let (w, h) = views.frame_size;
    full.iter()
        .map(|view| {
            let seen: Vec<bool> = observed::observed(view, frames, &views.intrinsics, w, h)
                .iter()
                .map(Option::is_some)
                .collect();
            observed::downsample_mask(&seen, w, h, views.downsample)
        })
        .collect()
}

/// Scores a finished map under one condition.
fn condition(
    fit: &mut MapFit,
    trajectory: &Views,
    scene: &Views,
    observed: Vec<Vec<bool>>,
) -> (ConditionResult, Renders) {
    let (trajectory_scores, trajectory_renders) = fit.score(trajectory);
    let scene = Views {
        observed: Some(observed),
        ..scene.clone()
    };
    let (scene_scores, scene_renders) = fit.score(&scene);
    (
        ConditionResult {
            trajectory: trajectory_scores,
            scene: scene_scores,
            keyframe_views_psnr_db: fit.keyframe_views_psnr_db(4),
            keyframes: fit.mapper.keyframes.len(),
            iterations: fit.iterations_used(),
            gaussians: fit.mapper.gaussians.len(),
        },
        Renders {
            trajectory: trajectory_renders,
            scene: scene_renders,
            observed: scene.observed.unwrap_or_default(),
        },
    )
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
pub(crate) fn agent(
    run: &EvalRun,
    sim: &Simulator,
    settings: &EvalSettings,
) -> Result<Box<dyn Policy>, EvalError> {
    run.agent.make(sim, agent_seed(run), settings.greedy)
}

/// The agent's sampling seed, from the start seed.
fn agent_seed(run: &EvalRun) -> u64 {
    derive_seed(run.seed, &[0x4147_454e])
}

fn map_seed(run: &EvalRun) -> u64 {
    derive_seed(run.seed, &[0x004d_4150])
}

/// Runs one evaluation; `colmap_workspace` keeps COLMAP's files there (else a temp dir).
/// The result depends only on (agent, scene, seed, settings).
pub fn evaluate(
    gpu: Arc<Gpu>,
    run: &EvalRun,
    settings: &EvalSettings,
    colmap_workspace: Option<&Path>,
) -> Result<Evaluated, EvalError> {
    settings.validate()?;
    let mut sim = simulator(gpu.clone(), run, settings)?;
    sim.reset(run.seed);
    let (scene, scene_full) = scene_views(&sim, settings)?;
    let surface = sample_surface(&sim.scene, settings.coverage_points, 0);
    let policy = agent(run, &sim, settings)?;
    let mut fit = MapFit::new(settings.map, map_seed(run));
    let t0 = std::time::Instant::now();
    let (capture, sim) = capture::capture(
        sim,
        policy,
        &CaptureSpec {
            steps: settings.steps,
            seed: run.seed,
            reward: &settings.reward,
            surface: &surface,
            limits: settings.completion,
            hold_out_every: settings.hold_out_every,
            map_every: settings.map.frames_every,
            trace_every: settings.trace_every,
        },
        Some((&mut fit, &scene)),
    )?;
    let capture_s = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    fit.finish();
    let trajectory = trajectory_views(&capture, &sim, settings);
    let mapped: Vec<Observation> = capture
        .mapped_with_index()
        .filter_map(|(_, f)| observation(f))
        .collect();
    let masks = observed_masks(&scene_full, &mapped, &scene);
    let (ground_truth, renders_gt) = condition(&mut fit, &trajectory, &scene, masks);
    let map_ply = vantage_recon::ply::write(&fit.mapper.gaussians);
    let map_s = t1.elapsed().as_secs_f64();
    let mut trace = capture.trace.clone();
    trace.push(TracePoint {
        step: settings.steps,
        keyframes: ground_truth.keyframes,
        scene_psnr_db: ground_truth.scene.psnr_db,
    });
    let t2 = std::time::Instant::now();
    let (colmap, renders_colmap) = if settings.colmap.run {
        let (r, renders) = colmap_condition(
            gpu,
            run,
            &capture,
            settings,
            (&trajectory, &scene, &scene_full),
            colmap_workspace,
        )?;
        (Some(r), Some(renders))
    } else {
        (None, None)
    };
    let colmap_s = t2.elapsed().as_secs_f64();
    let result = EvalResult {
        protocol: PROTOCOL,
        agent: run.agent.label(),
        policy_weights: run.agent.weights()?,
        scene: run.scene.to_string(),
        seed: run.seed,
        steps: settings.steps,
        keyframes: capture.keyframes.len(),
        frames_mapped: capture.mapped.len(),
        completion: capture.completion_keyframes,
        completion_all_frames: capture.completion_frames,
        path_length_m: capture.path_length_m(),
        collisions: capture.collisions(),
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
        trajectory_views: trajectory,
        scene_views: scene,
        renders_gt,
        renders_colmap,
        map_ply,
        sim,
    })
}

/// The frames COLMAP gets: every mapped frame, then evenly spaced others up to `max` (the
/// mapped ones alone, evenly thinned, if they exceed it), in capture order.
pub fn colmap_frames(frames: usize, mapped_keyframes: &[usize], max: usize) -> Vec<usize> {
    let mut pick: Vec<usize> = if mapped_keyframes.len() >= max {
        (0..max)
            .map(|i| mapped_keyframes[i * mapped_keyframes.len() / max])
            .collect()
    } else {
        let mut p = mapped_keyframes.to_vec();
        let room = max - p.len();
        let others: Vec<usize> = (0..frames)
            .filter(|i| !mapped_keyframes.contains(i))
            .collect();
        let take = room.min(others.len());
        p.extend((0..take).map(|i| others[i * others.len() / take.max(1)]));
        p
    };
    pick.sort_unstable();
    pick.dedup();
    pick
}

/// COLMAP by sequential matching over the capture's frames re-rendered at
/// `colmap.width`; its model aligned to the truth over every registered frame; the
/// registered mapped frames (at their aligned poses, at their own steps) fitted under the
/// same budget and scored like the ground-truth map.
fn colmap_condition(
    gpu: Arc<Gpu>,
    run: &EvalRun,
    capture: &Capture,
    settings: &EvalSettings,
    (trajectory, scene, scene_full): (&Views, &Views, &[Observation]),
    workspace: Option<&Path>,
) -> Result<(ColmapResult, Renders), EvalError> {
    let mapped: Vec<(usize, &OwnedFrame)> = capture.mapped_with_index().collect();
    let mapped_frames: Vec<usize> = mapped.iter().map(|(i, _)| *i).collect();
    let frames = colmap_frames(
        capture.trajectory.len(),
        &mapped_frames,
        settings.colmap.max_frames,
    );
    let cw = settings.colmap.width;
    let ch = (settings.height as u64 * cw as u64 / settings.width as u64).max(1) as u32;
    let hi = Simulator::with_gpu(gpu, &run.scene, SimConfig::sized(cw, ch), run.seed)?;
    let episode = EpisodeCapture {
        width: cw,
        height: ch,
        intrinsics: hi.config.intrinsics(),
        frames: frames
            .iter()
            .map(|&i| {
                let pose = capture.trajectory[i];
                hi.render_at(&pose).map(|o| CapturedFrame {
                    rgb: o.rgb,
                    world_from_camera: pose,
                })
            })
            .collect::<Result<_, _>>()?,
    };
    drop(hi);
    // an evaluation's capture is up to `colmap.max_frames` frames at 256²: its sequential
    // matching alone outlasted training's 300 s per step beside another run on a 2-core VM
    let colmap = ColmapReward {
        timeout: std::time::Duration::from_secs(1800),
        ..ColmapReward::default()
    };
    let registered = match workspace {
        Some(dir) => {
            std::fs::create_dir_all(dir).map_err(io(dir))?;
            colmap.reconstruct(&episode, dir)?
        }
        None => {
            let tmp = tempfile::tempdir().map_err(io(Path::new("(temp dir)")))?;
            colmap.reconstruct(&episode, tmp.path())?
        }
    };
    let model: Vec<Pose> = registered.iter().map(|r| r.model_from_camera).collect();
    let truth: Vec<Pose> = registered
        .iter()
        .map(|r| capture.trajectory[frames[r.index]])
        .collect();
    let aligned: Vec<Pose> = match align::align(&model, &truth) {
        Some(s) => model.iter().map(|m| s.apply_pose(m)).collect(),
        None => Vec::new(),
    };
    let (centre_error_m, rotation_error_deg) = align::pose_errors(&aligned, &truth);
    // the registered mapped frames, by frame index, at their aligned poses
    let estimate = |frame: usize| {
        registered
            .iter()
            .zip(&aligned)
            .find(|(r, _)| frames[r.index] == frame)
            .map(|(_, p)| *p)
    };
    let mut fit = MapFit::new(settings.map, map_seed(run));
    let (mut used, mut mapped_registered) = (Vec::new(), 0);
    let mut next = 0;
    for frame in 0..capture.trajectory.len() {
        while next < mapped.len() && mapped[next].0 == frame {
            if let Some(pose) = estimate(frame) {
                fit.add(&mapped[next].1.view(), &pose);
                used.extend(observation(mapped[next].1));
                mapped_registered += 1;
            }
            next += 1;
        }
        fit.step();
    }
    fit.finish();
    let masks = observed_masks(scene_full, &used, scene);
    let (map, renders) = condition(&mut fit, trajectory, scene, masks);
    Ok((
        ColmapResult {
            frames: frames.len(),
            registered: registered.len(),
            registration_rate: if frames.is_empty() {
                0.0
            } else {
                registered.len() as f32 / frames.len() as f32
            },
            mapped_registered,
            centre_error_m,
            rotation_error_deg,
            map,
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
    let sim = simulator(gpu, run, settings)?;
    let policy = agent(run, &sim, settings)?;
    let (capture, _) = capture::capture(
        sim,
        policy,
        &CaptureSpec {
            steps: settings.steps,
            seed: run.seed,
            reward: &settings.reward,
            surface: &[],
            limits: ViewLimits::ANY,
            hold_out_every: 0,
            map_every: 0,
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
        let refused = |set: &str, word| {
            vantage_testkit::refused(EvalSettings::load(None, &[set.into()]), &[word])
        };
        refused(
            "map.iterations_per_stepp=5",
            "did you mean `map.iterations_per_step`",
        );
        refused("held_out_poses=8", "scene_views");
        refused("reward.kind=novelty", "reward.mix");
    }

    #[test]
    fn colmap_gets_every_mapped_keyframe_then_evenly_spaced_frames() {
        let f = colmap_frames(100, &[0, 40, 41], 10);
        assert_eq!(f.len(), 10);
        assert!([0, 40, 41].iter().all(|k| f.contains(k)), "{f:?}");
        assert!(f.windows(2).all(|w| w[0] < w[1]), "in capture order: {f:?}");
        let all = colmap_frames(5, &[2], 200);
        assert_eq!(
            all,
            vec![0, 1, 2, 3, 4],
            "fewer frames than the cap: all of them"
        );
        let thinned = colmap_frames(50, &(0..50).collect::<Vec<_>>(), 5);
        assert_eq!(thinned, vec![0, 10, 20, 30, 40]);
    }

    #[test]
    fn agents_parse_with_their_choice() {
        assert_eq!(
            "coverage".parse::<EvalAgent>().unwrap(),
            EvalAgent::Coverage
        );
        assert_eq!("frontier".parse::<EvalAgent>().unwrap().label(), "frontier");
        let e = "frontier@greedy"
            .parse::<EvalAgent>()
            .unwrap_err()
            .to_string();
        assert!(e.contains("learned checkpoints only"), "{e}");
        let e = "random@fast".parse::<EvalAgent>().unwrap_err().to_string();
        assert!(e.contains("@greedy or @sampled"), "{e}");
    }
}
