//! Weighted sums of per-step rewards, each term normalised so that an episode of a reference
//! walk sums to about 1.0 (see [`typical_per_step`]).

use super::{RewardError, Score, Scorer};
use vantage_sim_bridge::wire::FrameView;

/// Mean raw per-step reward of each term under the seeded random walk at the training size
/// (200 steps on each of procedural scenes 0–3, 128² frames, default settings). The test
/// `typical_per_step_rewards_are_the_constants_weighted_divides_by` (runtime/tests/rewards.rs)
/// measures them and fails when one is more than 10 % off. Dividing by
/// `typical × episode_steps` makes such an episode sum to about 1.0.
pub fn typical_per_step(name: &str) -> f32 {
    match name {
        "sift_keyframe" => 0.176,
        "sift_matches" => 0.150,
        "novelty" => 0.302,
        "surface" => 0.0221,
        _ => 1.0,
    }
}

pub struct Term {
    pub weight: f32,
    /// Multiplies the raw reward (1 / (typical · episode steps), or 1 for raw).
    pub scale: f32,
    pub scorer: Box<dyn Scorer>,
}

/// `reward = Σ weight · scale · raw`; a keyframe when any term says so; keypoints and
/// inliers from the first term that reports keypoints.
pub struct Weighted {
    terms: Vec<Term>,
}

impl Weighted {
    /// `episode_steps = 0` keeps raw rewards.
    pub fn new(terms: Vec<(f32, Box<dyn Scorer>)>, episode_steps: u32) -> Self {
        let terms: Vec<Term> = terms
            .into_iter()
            .map(|(weight, scorer)| Term {
                weight,
                scale: if episode_steps == 0 {
                    1.0
                } else {
                    1.0 / (typical_per_step(scorer.name()) * episode_steps as f32)
                },
                scorer,
            })
            .collect();
        Weighted { terms }
    }
}

impl Scorer for Weighted {
    fn name(&self) -> &'static str {
        match self.terms.as_slice() {
            [t] => t.scorer.name(),
            _ => "weighted",
        }
    }

    fn reset(&mut self) {
        for t in &mut self.terms {
            t.scorer.reset();
        }
    }

    fn score(&mut self, frame: &FrameView) -> Result<Score, RewardError> {
        let mut out = Score::default();
        for t in self.terms.iter_mut() {
            let s = t.scorer.score(frame)?;
            out.reward += t.weight * t.scale * s.reward;
            out.keyframe |= s.keyframe;
            if out.keypoints == 0 {
                out.keypoints = s.keypoints;
                out.inliers = s.inliers;
            }
        }
        Ok(out)
    }
}
