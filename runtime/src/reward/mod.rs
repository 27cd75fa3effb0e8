//! Rewards and keyframe selection.

pub mod sift;
