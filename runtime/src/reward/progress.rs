//! `progress`: distance travelled since the previous frame, in forward steps (0.25 m = 1),
//! clamped to [0, 1]. Turning in place and walking into a wall earn nothing. Not a capture
//! reward: the trivial task the training tests learn (walk, and turn before walls).

use super::{RewardError, Score, Scorer};
use vantage_sim_bridge::wire::FrameView;

pub struct ProgressScorer {
    pub step_m: f32,
    previous: Option<glam::Vec3>,
}

impl ProgressScorer {
    pub fn new(step_m: f32) -> Self {
        ProgressScorer {
            step_m,
            previous: None,
        }
    }
}

impl Default for ProgressScorer {
    fn default() -> Self {
        Self::new(0.25)
    }
}

impl Scorer for ProgressScorer {
    fn name(&self) -> &'static str {
        "progress"
    }

    fn reset(&mut self) {
        self.previous = None;
    }

    fn score(&mut self, frame: &FrameView) -> Result<Score, RewardError> {
        let p = frame.header.world_from_camera.translation();
        let reward = match self.previous.replace(p) {
            Some(q) => ((p - q).length() / self.step_m).clamp(0.0, 1.0),
            None => 0.0,
        };
        Ok(Score {
            reward,
            ..Score::default()
        })
    }
}
