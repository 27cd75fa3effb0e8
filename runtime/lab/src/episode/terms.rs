//! The sparse terms of a training reward, evaluated on an episode's keyframes after it ends:
//! `colmap` (images registered / captured) and `psnr` (the 3DGS mapper fitted in lock-step
//! to the keyframes, rendered at held-out poses against the simulator's ground truth).

use super::EpisodeError;
use super::EpisodeTerm;
use crate::episode::colmap::ColmapReward;
use crate::episode::reward::{
    CapturedFrame, EpisodeCapture, EpisodeReward, PsnrReward, ViewCamera, ViewRenderer,
};
use serde::{Deserialize, Serialize};
use vantage_recon::mapper::{rgb_to_u8, Mapper, MapperConfig};
use vantage_runtime::keyframes::splat::{camera_of, insert_frame};
use vantage_sim_bridge::sim::Simulator;
use vantage_sim_bridge::wire::{FrameHeader, OwnedFrame, Pose};

/// The sparse episode-end terms of the reward mix (`colmap`, `psnr`) and how often they run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeRewardConfig {
    /// COLMAP runs on the episodes of every Kth update (the study: every epoch), except
    /// where PSNR runs.
    pub colmap_every: u32,
    /// PSNR of the map at held-out poses on every Kth update (the study: every 25), instead
    /// of COLMAP.
    pub psnr_every: u32,
    /// PSNR: mapper iterations after each keyframe and at the end (lock-step budget).
    pub mapper_iterations_per_keyframe: u32,
    pub mapper_final_iterations: u32,
    /// PSNR: keyframes are downsampled by this factor for the mapper.
    pub mapper_downsample: u32,
    /// PSNR: held-out poses per episode.
    pub held_out_poses: usize,
}

impl Default for EpisodeRewardConfig {
    fn default() -> Self {
        EpisodeRewardConfig {
            colmap_every: 1,
            psnr_every: 25,
            mapper_iterations_per_keyframe: 10,
            mapper_final_iterations: 100,
            mapper_downsample: 2,
            held_out_poses: 4,
        }
    }
}

struct MapView<'a>(&'a mut Mapper);

impl ViewRenderer for MapView<'_> {
    fn render(&mut self, pose: &Pose, cam: &ViewCamera, rgb: &mut [u8]) -> Result<(), String> {
        let camera = camera_of(pose, &cam.intrinsics, cam.width, cam.height, 1);
        rgb.copy_from_slice(&rgb_to_u8(&self.0.render(&camera).colour));
        Ok(())
    }
}

/// The scene's ground truth an episode's PSNR term is scored against: the embedded
/// [`Simulator`], or a bridge in another process asked through the control service.
pub trait GroundTruth {
    /// `n` held-out poses for the episode that started at `start` (seeded by `seed`).
    fn held_out_poses(&mut self, n: usize, seed: u64, start: &Pose) -> Result<Vec<Pose>, String>;
    /// The RGB8 view at `world_from_camera`, at the frames' size.
    fn render(&mut self, world_from_camera: &Pose) -> Result<Vec<u8>, String>;
}

impl GroundTruth for &Simulator {
    /// Free positions at least [`HELD_OUT_MIN_DISTANCE_M`](crate::bridge_driver::HELD_OUT_MIN_DISTANCE_M)
    /// from the start (the free-space map is the simulator's).
    fn held_out_poses(&mut self, n: usize, seed: u64, start: &Pose) -> Result<Vec<Pose>, String> {
        let t = start.translation();
        Ok(Simulator::held_out_poses(
            self,
            n,
            seed,
            glam::Vec2::new(t.x, t.z),
            crate::bridge_driver::HELD_OUT_MIN_DISTANCE_M,
        ))
    }

    fn render(&mut self, world_from_camera: &Pose) -> Result<Vec<u8>, String> {
        Ok(self
            .render_at(world_from_camera)
            .map_err(|e| e.to_string())?
            .rgb)
    }
}

struct TruthView<'a>(&'a mut dyn GroundTruth);

impl ViewRenderer for TruthView<'_> {
    fn render(&mut self, pose: &Pose, _: &ViewCamera, rgb: &mut [u8]) -> Result<(), String> {
        let view = self.0.render(pose)?;
        if view.len() != rgb.len() {
            return Err(format!(
                "the ground-truth view has {} bytes, the frames {} (another frame size?)",
                view.len(),
                rgb.len()
            ));
        }
        rgb.copy_from_slice(&view);
        Ok(())
    }
}

/// Which episode-end terms run on an update ([`EpisodeRewards::due`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Due {
    pub colmap: bool,
    pub psnr: bool,
}

impl Due {
    pub fn any(self) -> bool {
        self.colmap || self.psnr
    }
}

/// A term scheduled every `every` updates runs on `update` (0-based; 0 = never).
fn on(update: u64, every: u32) -> bool {
    every > 0 && update.is_multiple_of(every as u64)
}

pub struct EpisodeRewards {
    pub config: EpisodeRewardConfig,
    colmap: Option<(f32, ColmapReward)>,
    psnr: Option<f32>,
}

/// What the episode terms gave, for the log.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct EpisodeTerms {
    pub total: f32,
    pub colmap_registered: Option<f32>,
    pub psnr_db: Option<f32>,
    /// The empty map's PSNR at the same held-out poses (its background against the truth):
    /// the floor `psnr_db` is read against.
    pub psnr_empty_db: Option<f32>,
}

impl EpisodeRewards {
    pub fn new(terms: &[(f32, EpisodeTerm)], config: EpisodeRewardConfig) -> Self {
        let mut out = EpisodeRewards {
            config,
            colmap: None,
            psnr: None,
        };
        for &(w, t) in terms {
            match t {
                EpisodeTerm::Colmap => out.colmap = Some((w, ColmapReward::default())),
                EpisodeTerm::Psnr => out.psnr = Some(w),
            }
        }
        out
    }

    pub fn is_empty(&self) -> bool {
        self.colmap.is_none() && self.psnr.is_none()
    }

    /// The terms that run on `update` (0-based): the study's alternation. PSNR of the full
    /// model runs on every `psnr_every`th update *instead of* COLMAP, which runs on the
    /// other updates (every `colmap_every`th of them); never both on one update.
    pub fn due(&self, update: u64) -> Due {
        let psnr = self.psnr.is_some() && on(update, self.config.psnr_every);
        let colmap = self.colmap.is_some() && on(update, self.config.colmap_every) && !psnr;
        Due { colmap, psnr }
    }

    /// The weighted sum of the terms due on `update` over one episode's keyframes; `start`
    /// is the episode's first frame (its pose, size and intrinsics).
    pub fn evaluate(
        &mut self,
        update: u64,
        truth: &mut dyn GroundTruth,
        start: &FrameHeader,
        seed: u64,
        frames: &[OwnedFrame],
    ) -> Result<EpisodeTerms, EpisodeError> {
        let mut out = EpisodeTerms::default();
        let due = self.due(update);
        let (w, h) = (start.width, start.height);
        if let Some((weight, colmap)) = self.colmap.as_mut().filter(|_| due.colmap) {
            let capture = EpisodeCapture {
                width: w,
                height: h,
                intrinsics: start.intrinsics,
                frames: frames
                    .iter()
                    .map(|f| CapturedFrame {
                        rgb: f.view().rgb.to_vec(),
                        world_from_camera: f.header.world_from_camera,
                    })
                    .collect(),
            };
            let s = colmap.evaluate(&capture)?;
            out.total += *weight * s.normalised;
            out.colmap_registered = Some(s.raw);
        }
        if let Some(weight) = self.psnr.filter(|_| due.psnr) {
            let c = &self.config;
            let mut mapper = Mapper::new(MapperConfig {
                iterations_per_keyframe: c.mapper_iterations_per_keyframe,
                final_iterations: c.mapper_final_iterations,
                seed,
                ..MapperConfig::default()
            });
            for f in frames {
                insert_frame(
                    &mut mapper,
                    &f.view(),
                    &f.header.world_from_camera,
                    c.mapper_downsample,
                );
                mapper.iterate(c.mapper_iterations_per_keyframe);
            }
            mapper.refine(c.mapper_final_iterations);
            let held_out = truth
                .held_out_poses(c.held_out_poses, seed, &start.world_from_camera)
                .map_err(EpisodeError::GroundTruth)?;
            let views = EpisodeCapture {
                width: w,
                height: h,
                intrinsics: start.intrinsics,
                frames: Vec::new(),
            };
            let mut empty = Mapper::new(mapper.config);
            let floor = PsnrReward::new(MapView(&mut empty), TruthView(truth), held_out.clone())
                .evaluate(&views)?;
            let score = if frames.is_empty() {
                crate::episode::reward::EpisodeScore {
                    raw: 0.0,
                    normalised: 0.0,
                }
            } else {
                PsnrReward::new(MapView(&mut mapper), TruthView(truth), held_out)
                    .evaluate(&views)?
            };
            out.total += weight * score.normalised;
            out.psnr_db = Some(score.raw);
            out.psnr_empty_db = Some(floor.raw);
        }
        Ok(out)
    }
}
