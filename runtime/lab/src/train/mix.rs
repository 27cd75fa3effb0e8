//! Reward mixes: `"sift_keyframe+0.5*novelty"`, `"novelty+colmap+psnr"`.

use vantage_runtime::config::RewardConfig;
use vantage_runtime::reward::keyframe::SiftKeyframeScorer;
use vantage_runtime::reward::novelty::NoveltyScorer;
use vantage_runtime::reward::progress::ProgressScorer;
use vantage_runtime::reward::sift::SiftError;
use vantage_runtime::reward::sift_matches::SiftMatchesScorer;
use vantage_runtime::reward::weighted::Weighted;
use vantage_runtime::reward::Scorer;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepTerm {
    SiftKeyframe,
    SiftMatches,
    Novelty,
    Progress,
}

pub use crate::episode::EpisodeTerm;

#[derive(Debug, Clone, PartialEq, Default)]
pub struct RewardMix {
    pub step: Vec<(f32, StepTerm)>,
    pub episode: Vec<(f32, EpisodeTerm)>,
}

impl RewardMix {
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut mix = RewardMix::default();
        for part in text.split('+').map(str::trim) {
            let (weight, name) = match part.split_once('*') {
                Some((w, n)) => (
                    w.trim()
                        .parse::<f32>()
                        .ok()
                        .filter(|w| w.is_finite())
                        .ok_or_else(|| format!("{part:?}: {w:?} is not a weight"))?,
                    n.trim(),
                ),
                None => (1.0, part),
            };
            match name {
                "sift_keyframe" => mix.step.push((weight, StepTerm::SiftKeyframe)),
                "sift_matches" => mix.step.push((weight, StepTerm::SiftMatches)),
                "novelty" => mix.step.push((weight, StepTerm::Novelty)),
                "progress" => mix.step.push((weight, StepTerm::Progress)),
                "colmap" => mix.episode.push((weight, EpisodeTerm::Colmap)),
                "psnr" => mix.episode.push((weight, EpisodeTerm::Psnr)),
                other => {
                    return Err(format!(
                        "unknown term {other:?} in {text:?}: use sift_keyframe, sift_matches, novelty, progress, colmap or psnr, joined by + with optional weight*, e.g. \"sift_keyframe+0.5*novelty\""
                    ))
                }
            }
        }
        if mix.step.is_empty() && mix.episode.is_empty() {
            return Err("an empty reward".into());
        }
        Ok(mix)
    }

    /// The per-step scorer: the weighted terms, each normalised so a reference episode of
    /// `episode_steps` sums to about 1 (a mix of only episode terms still needs a scorer
    /// to select keyframes: `sift_keyframe` at weight 0).
    pub fn scorer(
        &self,
        settings: &RewardConfig,
        episode_steps: u32,
    ) -> Result<Box<dyn Scorer>, SiftError> {
        let mut terms: Vec<(f32, Box<dyn Scorer>)> = Vec::new();
        for &(w, t) in &self.step {
            let s: Box<dyn Scorer> = match t {
                StepTerm::SiftKeyframe => {
                    Box::new(SiftKeyframeScorer::new(settings.sift(), settings.keyframe)?)
                }
                StepTerm::SiftMatches => Box::new(SiftMatchesScorer::new(settings.sift())?),
                StepTerm::Novelty => Box::new(NoveltyScorer::new(settings.novelty)),
                StepTerm::Progress => Box::new(ProgressScorer::default()),
            };
            terms.push((w, s));
        }
        let selects_keyframes = self.step.iter().any(|(_, t)| *t == StepTerm::SiftKeyframe);
        if !self.episode.is_empty() && !selects_keyframes {
            terms.push((
                0.0,
                Box::new(SiftKeyframeScorer::new(settings.sift(), settings.keyframe)?),
            ));
        }
        Ok(Box::new(Weighted::new(terms, episode_steps)))
    }

    pub fn uses_sift(&self) -> bool {
        !self.episode.is_empty()
            || self
                .step
                .iter()
                .any(|(_, t)| matches!(t, StepTerm::SiftKeyframe | StepTerm::SiftMatches))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_mixes_and_names_bad_terms() {
        let m = RewardMix::parse("sift_keyframe + 0.5*novelty").unwrap();
        assert_eq!(
            m.step,
            vec![(1.0, StepTerm::SiftKeyframe), (0.5, StepTerm::Novelty)]
        );
        let m = RewardMix::parse("novelty+colmap+2*psnr").unwrap();
        assert_eq!(
            m.episode,
            vec![(1.0, EpisodeTerm::Colmap), (2.0, EpisodeTerm::Psnr)]
        );
        let e = RewardMix::parse("novelty+sift").unwrap_err();
        assert!(e.contains("\"sift\""), "{e}");
        assert!(RewardMix::parse("x*novelty")
            .unwrap_err()
            .contains("weight"));
    }
}
