//! Per-step rewards and keyframe selection: the study's per-step rewards (SIFT matches,
//! novelty), ours (SIFT keyframe overlap, new surface seen) and weighted combinations of them.
//!
//! Each implements [`Scorer`]: bounded, allocation-free after warm-up, called by the loop on
//! every accepted frame. The episode-end rewards (COLMAP registration, PSNR of the map at
//! held-out poses) run offline, after an episode: they live in `vantage-lab`'s `episode`.

pub mod keyframe;
pub mod mix;
pub mod novelty;
pub mod progress;
pub mod sift;
pub mod sift_matches;
pub mod surface;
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
    #[error("invalid reward input: {0}")]
    Input(String),
    /// A mix that does not parse, or names a term this caller cannot score.
    #[error("reward.mix: {0}")]
    Mix(String),
}

/// A per-step reward. Zero keypoints (black, saturated, textureless frames) is a valid
/// reward of 0, never an error.
pub trait Scorer {
    fn name(&self) -> &'static str;
    fn score(&mut self, frame: &FrameView) -> Result<Score, RewardError>;
    /// A new episode starts (the frames' episode id changed): forget the last one.
    fn reset(&mut self) {}
}
