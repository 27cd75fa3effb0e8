//! Reward mixes: `"sift_keyframe"`, `"sift_keyframe+0.5*novelty"`, `"novelty+colmap+psnr"` —
//! the one way `vantage run`, `vantage eval` and `vantage train` name their reward.
//!
//! Per-step terms are scored here; episode-end terms (`colmap`, `psnr`) are only named here
//! and evaluated offline by `vantage-lab` after an episode.

/// A term scored on every accepted frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepTerm {
    /// Ours: SIFT overlap with the last keyframe, banded, gated by baseline.
    SiftKeyframe,
    /// The study's: SIFT ratio-test matches with the previous frame.
    SiftMatches,
    /// The study's baseline: 0.5 pose novelty + 0.5 image novelty.
    Novelty,
    /// Distance walked (the trivial task of the training tests).
    Progress,
    /// Ours, dense: the share of depth samples on surface the episode had not seen.
    Surface,
}

/// A term scored once, at the end of an episode (offline: `vantage-lab`'s `episode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpisodeTerm {
    /// Images COLMAP registers / images captured.
    Colmap,
    /// PSNR of the map fitted to the keyframes at held-out poses.
    Psnr,
}

/// A parsed mix: weighted per-step and episode-end terms.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RewardMix {
    pub step: Vec<(f32, StepTerm)>,
    pub episode: Vec<(f32, EpisodeTerm)>,
}

impl RewardMix {
    /// `[weight*]term` joined by `+`; the error names the part that is wrong.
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
                "surface" => mix.step.push((weight, StepTerm::Surface)),
                "colmap" => mix.episode.push((weight, EpisodeTerm::Colmap)),
                "psnr" => mix.episode.push((weight, EpisodeTerm::Psnr)),
                other => {
                    return Err(format!(
                        "unknown term {other:?} in {text:?}: use sift_keyframe, sift_matches, novelty, progress, surface, colmap or psnr, joined by + with optional weight*, e.g. \"sift_keyframe+0.5*novelty\""
                    ))
                }
            }
        }
        if mix.step.is_empty() && mix.episode.is_empty() {
            return Err("an empty reward".into());
        }
        Ok(mix)
    }

    /// The mix needs SIFT (a SIFT term, or episode terms, whose keyframes SIFT selects).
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
