//! Rewards and keyframe selection: the study's per-step rewards (SIFT matches, novelty), ours
//! (SIFT keyframe overlap), weighted combinations, and the episode-end rewards (COLMAP
//! registration, PSNR of the map at held-out poses).
//!
//! Per-step rewards implement [`Scorer`]: bounded, allocation-free after warm-up, called by
//! the loop on every accepted frame. Episode rewards implement [`episode::EpisodeReward`] and
//! run beside the loop, after an episode.

pub mod colmap;
pub mod episode;
pub mod keyframe;
pub mod novelty;
pub mod progress;
pub mod sift;
pub mod sift_matches;
pub mod weighted;

use thiserror::Error;
use vantage_sim_bridge::wire::FrameView;

/// What a per-step reward says about one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Score {
    pub reward: f32,
    /// The frame should go to the mapper.
    pub keyframe: bool,
    pub keypoints: usize,
    pub inliers: usize,
}

#[derive(Debug, Error)]
pub enum RewardError {
    #[error(transparent)]
    Sift(#[from] sift::SiftError),
    #[error("{0}")]
    Colmap(String),
    #[error("map render: {0}")]
    Render(String),
    #[error("invalid reward input: {0}")]
    Input(String),
    /// The simulator could not give the held-out views (a bridge that stopped answering).
    #[error("ground truth: {0}")]
    GroundTruth(String),
}

/// A per-step reward. Zero keypoints (black, saturated, textureless frames) is a valid
/// reward of 0, never an error.
pub trait Scorer {
    fn name(&self) -> &'static str;
    fn score(&mut self, frame: &FrameView) -> Result<Score, RewardError>;
    /// A new episode starts (the frames' episode id changed): forget the last one.
    fn reset(&mut self) {}
}
