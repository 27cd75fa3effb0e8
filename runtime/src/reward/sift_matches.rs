//! `sift_matches`, the study's reward: the number of SIFT matches (Lowe's ratio test, 0.75)
//! between the new frame and the previous one, normalised by the keypoint budget
//! (`max_features`), so 1.0 means every allowed keypoint found its match.

use super::sift::{Features, SiftConfig, SiftEngine, SiftError};
use super::{RewardError, Score, Scorer};
use vantage_sim_bridge::wire::FrameView;

pub struct SiftMatchesScorer {
    engine: SiftEngine,
    previous: Features,
    current: Features,
    have_previous: bool,
    budget: f32,
}

impl SiftMatchesScorer {
    pub fn new(sift: SiftConfig) -> Result<Self, SiftError> {
        let budget = if sift.max_features > 0 {
            sift.max_features as f32
        } else {
            // no cap: normalise by a typical count at 128 px
            500.0
        };
        Ok(SiftMatchesScorer {
            engine: SiftEngine::new(sift)?,
            previous: Features::default(),
            current: Features::default(),
            have_previous: false,
            budget,
        })
    }
}

impl Scorer for SiftMatchesScorer {
    fn name(&self) -> &'static str {
        "sift_matches"
    }

    fn reset(&mut self) {
        self.have_previous = false;
    }

    fn score(&mut self, frame: &FrameView) -> Result<Score, RewardError> {
        let (w, h) = (frame.header.width, frame.header.height);
        let keypoints = self.engine.detect(frame.rgb, w, h, &mut self.current)?;
        let matches = if self.have_previous {
            self.engine.ratio_matches(&self.previous, &self.current)?
        } else {
            0
        };
        std::mem::swap(&mut self.previous, &mut self.current);
        self.have_previous = true;
        Ok(Score {
            reward: (matches as f32 / self.budget).min(1.0),
            keyframe: false,
            keypoints,
            inliers: matches,
        })
    }
}
