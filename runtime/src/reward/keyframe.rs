//! The first keyframe scorer behind the loop's reward trait: SIFT overlap with the last
//! keyframe. A frame becomes a keyframe when its overlap `inliers / keyframe keypoints`
//! drops below `overlap_threshold` while it is still matchable (`inliers >= min_inliers`);
//! the reward is that band: 1 for a new-but-matchable view, 0 for a redundant or lost one.

use super::sift::{Features, SiftConfig, SiftEngine, SiftError};
use vantage_sim_bridge::wire::FrameView;

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Score {
    pub reward: f32,
    pub keyframe: bool,
    pub keypoints: usize,
    pub inliers: usize,
}

pub trait Scorer {
    fn name(&self) -> &'static str;
    fn score(&mut self, frame: &FrameView) -> Result<Score, SiftError>;
}

pub struct SiftKeyframeScorer {
    engine: SiftEngine,
    keyframe: Features,
    current: Features,
    have_keyframe: bool,
    pub overlap_threshold: f32,
    pub min_inliers: usize,
    /// Times the reference was replaced because the overlap was lost.
    pub relocalisations: u64,
}

impl SiftKeyframeScorer {
    pub fn new(config: SiftConfig) -> Result<Self, SiftError> {
        Ok(SiftKeyframeScorer {
            engine: SiftEngine::new(config)?,
            keyframe: Features::default(),
            current: Features::default(),
            have_keyframe: false,
            overlap_threshold: 0.5,
            min_inliers: 15,
            relocalisations: 0,
        })
    }
}

impl Scorer for SiftKeyframeScorer {
    fn name(&self) -> &'static str {
        "sift_keyframe"
    }

    fn score(&mut self, frame: &FrameView) -> Result<Score, SiftError> {
        let (w, h) = (frame.header.width, frame.header.height);
        let keypoints = self.engine.detect(frame.rgb, w, h, &mut self.current)?;
        if !self.have_keyframe {
            let keyframe = keypoints > 0;
            if keyframe {
                std::mem::swap(&mut self.keyframe, &mut self.current);
                self.have_keyframe = true;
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
                .match_pair(&self.keyframe, &self.current, &frame.header.intrinsics, w)?;
        let overlap = m.inliers as f32 / self.keyframe.len().max(1) as f32;
        let keyframe = overlap < self.overlap_threshold && m.inliers >= self.min_inliers;
        if keyframe {
            std::mem::swap(&mut self.keyframe, &mut self.current);
        } else if m.inliers < self.min_inliers && keypoints >= self.min_inliers {
            // overlap lost (a jump, a fast turn): start again from this view, unrewarded,
            // so the reference is never stuck on a view the camera cannot return to
            std::mem::swap(&mut self.keyframe, &mut self.current);
            self.relocalisations += 1;
        }
        Ok(Score {
            reward: keyframe as u8 as f32,
            keyframe,
            keypoints,
            inliers: m.inliers,
        })
    }
}
