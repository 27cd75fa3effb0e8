//! `sift_keyframe`, our per-step reward and keyframe rule: SIFT on the grey frame (the
//! shared-memory pixels wrapped in a `Mat` without a copy), matched against the last
//! keyframe with the ratio test and an essential-matrix RANSAC (intrinsics known).
//!
//! With `overlap = inliers / reference keypoints` and `gate = min(1, baseline / min_baseline)`
//! (camera centre moved since the last keyframe, from the frame's pose; 1 without a pose):
//!
//! ```text
//! band(o) = 0                               if inliers < min_inliers   (overlap lost)
//!           o / band_low                    if o < band_low            (little overlap left)
//!           1                               if band_low ≤ o ≤ band_high
//!           (1 − o) / (1 − band_high)       if o > band_high           (nothing new)
//! reward  = band(overlap) · gate
//! keyframe ⇔ overlap < overlap_threshold ∧ inliers ≥ min_inliers ∧ baseline ≥ min_baseline
//! ```
//!
//! Why: a 3DGS map needs views that still match (so poses and colours agree) but show
//! something new, and it needs parallax — views from one centre triangulate nothing, and a
//! pure rotation fools the essential-matrix check (every match fits some E when t = 0). The
//! defaults come from `cargo run --release -p vantage-runtime --example overlap_probe` on
//! procedural scenes at 256² (SIFT at 128 px): one 0.25 m step keeps overlap 0.42–0.46, two
//! 0.21–0.36, one 10° turn 0.39–0.53, and overlap reaches ~0.05 (≈15 inliers) after 4–8 steps.
//! So the band [0.1, 0.3] rewards views one to three steps from the keyframe, and a keyframe
//! is taken every two or three steps of walking, while spinning in place takes none. When
//! overlap is lost (a jump, a fast turn) the reference restarts from the current view,
//! unrewarded, so it never stays stuck on a view the camera cannot return to. (Keyframes on
//! rotation alone were tried — every 45° while still matchable — and gave as many keyframes
//! spinning in place as walking a loop, 8 against 7 in the test of that name.)

use super::sift::{Features, SiftConfig, SiftEngine, SiftError};
use super::{RewardError, Score, Scorer};
use serde::{Deserialize, Serialize};
use vantage_sim_bridge::wire::{FrameView, Pose, PoseQuality};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KeyframeConfig {
    /// A frame becomes a keyframe when inliers / reference keypoints drops below this…
    pub overlap_threshold: f32,
    /// …while it still has at least this many inliers (still matchable)…
    pub min_inliers: usize,
    /// …and the camera centre moved at least this far since the last keyframe, metres.
    pub min_baseline_m: f32,
    /// Overlap in [band_low, band_high] earns the full reward.
    pub band_low: f32,
    pub band_high: f32,
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        KeyframeConfig {
            overlap_threshold: 0.25,
            min_inliers: 15,
            min_baseline_m: 0.2,
            band_low: 0.1,
            band_high: 0.3,
        }
    }
}

/// The band of the module docs.
pub fn band(overlap: f32, inliers: usize, c: &KeyframeConfig) -> f32 {
    if inliers < c.min_inliers {
        0.0
    } else if overlap < c.band_low {
        overlap / c.band_low
    } else if overlap <= c.band_high {
        1.0
    } else {
        ((1.0 - overlap) / (1.0 - c.band_high)).max(0.0)
    }
}

pub struct SiftKeyframeScorer {
    engine: SiftEngine,
    reference: Features,
    current: Features,
    have_reference: bool,
    /// Pose of the last keyframe, when poses are known.
    keyframe_pose: Option<Pose>,
    pub config: KeyframeConfig,
    /// Times the reference was replaced because the overlap was lost.
    pub relocalisations: u64,
}

impl SiftKeyframeScorer {
    pub fn new(sift: SiftConfig, config: KeyframeConfig) -> Result<Self, SiftError> {
        Ok(SiftKeyframeScorer {
            engine: SiftEngine::new(sift)?,
            reference: Features::default(),
            current: Features::default(),
            have_reference: false,
            keyframe_pose: None,
            config,
            relocalisations: 0,
        })
    }

    fn take_as_reference(&mut self) {
        std::mem::swap(&mut self.reference, &mut self.current);
        self.have_reference = true;
    }
}

fn pose_of(frame: &FrameView) -> Option<Pose> {
    (frame.pose_quality() != PoseQuality::Invalid).then_some(frame.header.world_from_camera)
}

/// Camera-centre distance between two poses, metres.
fn baseline(a: &Pose, b: &Pose) -> f32 {
    (a.translation() - b.translation()).length()
}

impl Scorer for SiftKeyframeScorer {
    fn name(&self) -> &'static str {
        "sift_keyframe"
    }

    fn reset(&mut self) {
        self.have_reference = false;
        self.keyframe_pose = None;
    }

    fn score(&mut self, frame: &FrameView) -> Result<Score, RewardError> {
        let (w, h) = (frame.header.width, frame.header.height);
        let keypoints = self.engine.detect(frame.rgb, w, h, &mut self.current)?;
        let here = pose_of(frame);
        if !self.have_reference {
            // the first matchable view of an episode is its first keyframe
            let keyframe = keypoints >= self.config.min_inliers;
            if keyframe {
                self.take_as_reference();
                self.keyframe_pose = here;
            }
            return Ok(Score {
                reward: 0.0,
                keyframe,
                keypoints,
                inliers: 0,
            });
        }
        let m =
            self.engine
                .match_pair(&self.reference, &self.current, &frame.header.intrinsics, w)?;
        let c = self.config;
        let overlap = m.inliers as f32 / self.reference.len().max(1) as f32;
        let moved = match (&here, &self.keyframe_pose) {
            (Some(a), Some(b)) => Some(baseline(a, b)),
            _ => None,
        };
        let gate = moved.map_or(1.0, |b| (b / c.min_baseline_m.max(1e-6)).min(1.0));
        let reward = band(overlap, m.inliers, &c) * gate;
        let keyframe = overlap < c.overlap_threshold
            && m.inliers >= c.min_inliers
            && moved.is_none_or(|b| b >= c.min_baseline_m);
        if keyframe {
            self.take_as_reference();
            self.keyframe_pose = here;
        } else if m.inliers < c.min_inliers && keypoints >= c.min_inliers {
            // the new reference's pose goes with its image, or the baseline gate would
            // measure the next frames from a view the reference no longer holds
            self.take_as_reference();
            self.keyframe_pose = here;
            self.relocalisations += 1;
        }
        Ok(Score {
            reward,
            keyframe,
            keypoints,
            inliers: m.inliers,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_band_rewards_overlap_kept_but_view_changed() {
        let c = KeyframeConfig::default();
        assert_eq!(band(0.2, 100, &c), 1.0);
        assert_eq!(band(0.2, 10, &c), 0.0, "below min_inliers: lost");
        assert!((band(0.05, 20, &c) - 0.5).abs() < 1e-6);
        assert!((band(0.65, 200, &c) - 0.5).abs() < 1e-6);
        assert_eq!(band(1.0, 300, &c), 0.0, "the same view again: nothing new");
    }
}
