//! The runtime's configuration: every knob of `vantage run` in one TOML file, with
//! command-line overrides applied on top (`--set section.key=value`, or the named flags).

use crate::agents::learned::Choice;
use crate::agents::{AgentOptions, AgentSpec, FrontierConfig, Policy};
use crate::onboard::LoopSettings;
use crate::reward::keyframe::{KeyframeConfig, SiftKeyframeScorer};
use crate::reward::novelty::{NoveltyConfig, NoveltyScorer};
use crate::reward::sift::{SiftConfig, SiftError};
use crate::reward::sift_matches::SiftMatchesScorer;
use crate::reward::weighted::Weighted;
use crate::reward::Scorer;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;
use vantage_sim_bridge::wire::{frame_layout, ServiceNames};

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("reading {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("--set {0:?}: expected section.key=value, e.g. --set policy.kind=\"frontier\" or --set rate_hz=30")]
    Override(String),
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnMissingSource {
    /// Wait until a camera source appears (logging every 5 s).
    Wait,
    /// Exit with an error after `source.wait_s`.
    Exit,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SourceConfig {
    /// What to do when no camera source publishes at start.
    pub on_missing: OnMissingSource,
    /// How long to wait for a source (and its first frame) before giving up, seconds.
    pub wait_s: f64,
    /// A source silent this long is lost: the loop publishes `stop`, seconds.
    pub timeout_s: f64,
}

impl Default for SourceConfig {
    fn default() -> Self {
        SourceConfig {
            on_missing: OnMissingSource::Exit,
            wait_s: 60.0,
            timeout_s: 1.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// Seeded uniform choice over the motion primitives.
    Random,
    /// Walk forward, turn away from walls.
    Scripted,
    /// Frontier exploration over an occupancy grid from depth.
    Frontier,
    /// A trained actor-critic checkpoint (`policy.checkpoint`).
    Learned,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    pub kind: PolicyKind,
    /// Seed of the random policy.
    pub seed: u64,
    /// Scripted: turn away from anything nearer than this in the centre of the depth, metres.
    pub clearance_m: f32,
    /// Learned: the checkpoint (a run folder, `.json` or `.safetensors`).
    pub checkpoint: String,
    /// Learned: take the most likely action (false: sample, seeded by `seed`).
    pub greedy: bool,
    pub frontier: FrontierConfig,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            kind: PolicyKind::Scripted,
            seed: 0,
            clearance_m: 1.0,
            checkpoint: String::new(),
            greedy: true,
            frontier: FrontierConfig::default(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardKind {
    /// Ours: SIFT overlap with the last keyframe, banded, gated by baseline.
    SiftKeyframe,
    /// The study's: SIFT ratio-test matches with the previous frame.
    SiftMatches,
    /// The study's baseline: 0.5 pose novelty + 0.5 image novelty.
    Novelty,
    /// Ours combined: weights.sift_keyframe · sift_keyframe + weights.novelty · novelty.
    SiftKeyframeNovelty,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardWeights {
    pub sift_keyframe: f32,
    pub novelty: f32,
}

impl Default for RewardWeights {
    fn default() -> Self {
        RewardWeights {
            sift_keyframe: 1.0,
            novelty: 0.5,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    pub kind: RewardKind,
    /// Per-step rewards are scaled so an episode this long sums to about 1.0 under the
    /// reference random walk; 0 keeps raw rewards (each in [0, 1] per step).
    pub episode_steps: u32,
    /// SIFT runs on frames resized to this width (0 = full size).
    pub working_width: u32,
    /// Strongest keypoints kept per frame.
    pub max_features: i32,
    /// Lowe's ratio test.
    pub ratio: f32,
    /// RANSAC inlier threshold at the working size, pixels.
    pub ransac_threshold_px: f64,
    pub keyframe: KeyframeConfig,
    pub novelty: NoveltyConfig,
    pub weights: RewardWeights,
}

impl Default for RewardConfig {
    fn default() -> Self {
        let s = SiftConfig::default();
        RewardConfig {
            kind: RewardKind::SiftKeyframe,
            episode_steps: 0,
            working_width: s.working_width,
            max_features: s.max_features,
            ratio: s.ratio,
            ransac_threshold_px: s.ransac_threshold_px,
            keyframe: KeyframeConfig::default(),
            novelty: NoveltyConfig::default(),
            weights: RewardWeights::default(),
        }
    }
}

impl RewardConfig {
    pub fn sift(&self) -> SiftConfig {
        SiftConfig {
            working_width: self.working_width,
            max_features: self.max_features,
            ratio: self.ratio,
            ransac_threshold_px: self.ransac_threshold_px,
        }
    }

    /// The configured per-step reward, normalised as configured.
    pub fn make_scorer(&self) -> Result<Box<dyn Scorer>, SiftError> {
        let keyframe = || -> Result<Box<dyn Scorer>, SiftError> {
            Ok(Box::new(SiftKeyframeScorer::new(
                self.sift(),
                self.keyframe,
            )?))
        };
        let novelty = || -> Box<dyn Scorer> { Box::new(NoveltyScorer::new(self.novelty)) };
        let terms: Vec<(f32, Box<dyn Scorer>)> = match self.kind {
            RewardKind::SiftKeyframe => vec![(1.0, keyframe()?)],
            RewardKind::SiftMatches => vec![(1.0, Box::new(SiftMatchesScorer::new(self.sift())?))],
            RewardKind::Novelty => vec![(1.0, novelty())],
            RewardKind::SiftKeyframeNovelty => vec![
                (self.weights.sift_keyframe, keyframe()?),
                (self.weights.novelty, novelty()),
            ],
        };
        Ok(Box::new(Weighted::new(terms, self.episode_steps)))
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapperConfig {
    /// Run the keyframe consumer beside the loop.
    pub enabled: bool,
    /// Keyframes queued for a slow mapper before the oldest are dropped.
    pub buffer: usize,
    /// The mapper thread's nice value (0–19): on a small machine it yields to the loop.
    pub nice: i32,
}

impl Default for MapperConfig {
    fn default() -> Self {
        MapperConfig {
            enabled: true,
            buffer: 8,
            nice: 10,
        }
    }
}

/// Everything `vantage run` needs. Unknown keys are errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// How long to run, seconds; 0 = until Ctrl-C / SIGTERM.
    pub seconds: f64,
    /// Expected frame width and height; frames of another size are rejected (0 = any).
    pub width: u32,
    pub height: u32,
    /// Service prefix shared with the camera source (`<prefix>/camera/frames`, ...).
    pub prefix: String,
    /// Action time-to-live: the motion side stops if no newer action comes, seconds.
    pub action_ttl_s: f64,
    pub source: SourceConfig,
    pub policy: PolicyConfig,
    pub reward: RewardConfig,
    pub mapper: MapperConfig,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            rate_hz: 10.0,
            seconds: 0.0,
            width: 256,
            height: 256,
            prefix: "vantage".into(),
            action_ttl_s: 1.0,
            source: SourceConfig::default(),
            policy: PolicyConfig::default(),
            reward: RewardConfig::default(),
            mapper: MapperConfig::default(),
        }
    }
}

/// Sets `dotted.key = value` in a TOML table; `value` is TOML (`"frontier"`, `30`, `true`),
/// and a bare word is taken as a string.
pub(crate) fn set_dotted(table: &mut toml::Table, assignment: &str) -> Result<(), ConfigError> {
    let (key, value) = assignment
        .split_once('=')
        .ok_or_else(|| ConfigError::Override(assignment.into()))?;
    let (key, value) = (key.trim(), value.trim());
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(ConfigError::Override(assignment.into()));
    }
    let parsed: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {value}")) {
        Ok(mut t) => t.remove("v").expect("just parsed"),
        Err(_) => toml::Value::String(value.to_string()),
    };
    let parts: Vec<&str> = key.split('.').collect();
    let mut node = table;
    for part in &parts[..parts.len() - 1] {
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = entry.as_table_mut().ok_or_else(|| {
            ConfigError::Override(format!("{assignment} ({part} is not a section)"))
        })?;
    }
    node.insert(parts[parts.len() - 1].to_string(), parsed);
    Ok(())
}

/// Defaults < the TOML `file` (if any) < `overrides` (`section.key=value`), deserialised
/// into `T` (unknown keys are errors when `T` denies them).
pub fn load_layered<T: serde::de::DeserializeOwned>(
    file: Option<&Path>,
    overrides: &[String],
) -> Result<T, ConfigError> {
    let (mut table, origin) = match file {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
                path: path.display().to_string(),
                source,
            })?;
            let table = toml::from_str::<toml::Table>(&text).map_err(|e| ConfigError::Parse {
                origin: path.display().to_string(),
                message: e.to_string(),
            })?;
            (table, path.display().to_string())
        }
        None => (toml::Table::new(), "built-in defaults".to_string()),
    };
    for o in overrides {
        set_dotted(&mut table, o)?;
    }
    let origin = if overrides.is_empty() {
        origin
    } else {
        format!("{origin} with command-line overrides")
    };
    T::deserialize(toml::Value::Table(table)).map_err(|e| ConfigError::Parse {
        origin,
        message: e.to_string(),
    })
}

impl RunConfig {
    /// Defaults < the file (if any) < `overrides` (`section.key=value`), then validated.
    pub fn load(file: Option<&Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        let config: RunConfig = load_layered(file, overrides)?;
        config.validate()?;
        Ok(config)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if !(self.rate_hz > 0.0 && self.rate_hz <= 1000.0) {
            return bad(format!("rate_hz = {} must be in (0, 1000]", self.rate_hz));
        }
        if self.seconds.is_nan() || self.seconds < 0.0 {
            return bad(format!(
                "seconds = {} must be >= 0 (0 runs until Ctrl-C)",
                self.seconds
            ));
        }
        if (self.width == 0) != (self.height == 0) {
            return bad("width and height must both be 0 (any size) or both set".into());
        }
        let negative = |x: f64| x.is_nan() || x < 0.0;
        if negative(self.action_ttl_s)
            || negative(self.source.wait_s)
            || negative(self.source.timeout_s)
            || self.source.timeout_s == 0.0
        {
            return bad("action_ttl_s, source.wait_s must be >= 0 and source.timeout_s > 0".into());
        }
        if !(0..=19).contains(&self.mapper.nice) {
            return bad(format!(
                "mapper.nice = {} must be in 0..=19",
                self.mapper.nice
            ));
        }
        if self.mapper.buffer == 0
            || self.mapper.buffer > vantage_sim_bridge::wire::KEYFRAME_BUFFER_MAX
        {
            return bad(format!(
                "mapper.buffer = {} must be in 1..={}",
                self.mapper.buffer,
                vantage_sim_bridge::wire::KEYFRAME_BUFFER_MAX
            ));
        }
        let k = &self.reward.keyframe;
        let valid = k.overlap_threshold > 0.0
            && k.overlap_threshold <= 1.0
            && 0.0 < k.band_low
            && k.band_low <= k.band_high
            && k.band_high < 1.0;
        if !valid {
            return bad(
                "reward.keyframe: overlap_threshold in (0, 1] and 0 < band_low <= band_high < 1"
                    .into(),
            );
        }
        if self.reward.novelty.capacity == 0 || self.reward.novelty.capacity > 65_536 {
            return bad("reward.novelty.capacity must be in 1..=65536".into());
        }
        let f = &self.policy.frontier;
        if !(f.cell_m > 0.0
            && f.half_extent_m > f.cell_m * 4.0
            && f.half_extent_m / f.cell_m <= 2000.0)
        {
            return bad(
                "policy.frontier: cell_m > 0 and 4 cells < half_extent_m <= 2000 cells".into(),
            );
        }
        if self.policy.kind == PolicyKind::Learned && self.policy.checkpoint.is_empty() {
            return bad("policy.kind = \"learned\" needs policy.checkpoint (a run folder or its policy.json), e.g. --set policy.checkpoint=policies/sift_keyframe_novelty".into());
        }
        Ok(())
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("the config serialises")
    }

    pub fn names(&self) -> ServiceNames {
        ServiceNames::with_prefix(&self.prefix)
    }

    pub fn loop_settings(&self) -> LoopSettings {
        let size = (self.width > 0).then_some((self.width, self.height));
        let (w, h) = size.unwrap_or((256, 256));
        LoopSettings {
            action_ttl_ns: (self.action_ttl_s * 1e9) as u64,
            source_timeout_ns: (self.source.timeout_s * 1e9) as u64,
            expect_size: size,
            keyframe_slot_bytes: frame_layout(w, h, true).0,
        }
    }

    /// The agent the settings name (`policy.kind`, and `policy.checkpoint` when learned: a
    /// relative checkpoint missing from the working folder is looked up under the data root,
    /// as [`crate::agents::learned::resolve_checkpoint`] does).
    pub fn agent(&self) -> AgentSpec {
        match self.policy.kind {
            PolicyKind::Random => AgentSpec::Random,
            PolicyKind::Scripted => AgentSpec::Scripted,
            PolicyKind::Frontier => AgentSpec::Frontier,
            PolicyKind::Learned => AgentSpec::Learned(crate::agents::learned::resolve_checkpoint(
                &PathBuf::from(&self.policy.checkpoint),
            )),
        }
    }

    pub fn make_policy(&self) -> Result<Box<dyn Policy>, vantage_policy::PolicyError> {
        self.agent().make(&AgentOptions {
            seed: self.policy.seed,
            choice: Choice::greedy_if(self.policy.greedy),
            clearance_m: self.policy.clearance_m,
            frontier: self.policy.frontier,
        })
    }

    pub fn make_scorer(&self) -> Result<Box<dyn Scorer>, SiftError> {
        self.reward.make_scorer()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_through_toml() {
        let c = RunConfig::default();
        let back: RunConfig = toml::from_str(&c.to_toml()).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn the_documented_example_is_exactly_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/vantage.toml");
        assert_eq!(
            RunConfig::load(Some(&path), &[]).unwrap(),
            RunConfig::default()
        );
        // and it names every key the defaults have
        let text = std::fs::read_to_string(&path).unwrap();
        let documented: toml::Table = toml::from_str(&text).unwrap();
        let defaults: toml::Table = toml::from_str(&RunConfig::default().to_toml()).unwrap();
        assert_eq!(documented, defaults);
    }

    #[test]
    fn file_then_overrides_layer_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.toml");
        std::fs::write(
            &path,
            "rate_hz = 30\n[policy]\nkind = \"random\"\nseed = 4\n",
        )
        .unwrap();
        let c = RunConfig::load(
            Some(&path),
            &["policy.kind=frontier".into(), "mapper.buffer=3".into()],
        )
        .unwrap();
        assert_eq!(c.rate_hz, 30.0);
        assert_eq!(c.policy.kind, PolicyKind::Frontier);
        assert_eq!(c.policy.seed, 4);
        assert_eq!(c.mapper.buffer, 3);
        assert_eq!(c.reward, RewardConfig::default());
    }

    #[test]
    fn unknown_keys_and_bad_values_are_clear_errors() {
        let e = RunConfig::load(None, &["rate_hzz=3".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("rate_hzz"), "{e}");
        let e = RunConfig::load(None, &["policy.kind=teleport".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("teleport") && e.contains("frontier"), "{e}");
        let e = RunConfig::load(None, &["rate_hz=0".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("rate_hz"), "{e}");
        let e = RunConfig::load(None, &["novalue".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("section.key=value"), "{e}");
        let e = RunConfig::load(Some(Path::new("/nonexistent/run.toml")), &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/run.toml"), "{e}");
    }
}
