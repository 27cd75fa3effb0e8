//! Rewards and keyframe selection.

pub mod keyframe;
pub mod sift;
