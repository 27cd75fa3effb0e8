//! `vantage train` settings: one TOML (`runtime/lab/config/train.toml` documents every key and
//! equals these defaults), with `--set key=value` and the named flags on top.

pub use crate::episode::terms::EpisodeRewardConfig;
use serde::{Deserialize, Serialize};
use vantage_policy::ppo::PpoConfig;
use vantage_policy::{ActionSet, Arch, ObsSpec};
use vantage_runtime::agents::FrontierConfig;
use vantage_runtime::config::{moved_reward_keys, ConfigError, RewardConfig};
use vantage_runtime::layered::Settings;
use vantage_runtime::reward::mix::RewardMix;

/// The network's shape and what it sees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetConfig {
    pub obs_width: u32,
    pub obs_height: u32,
    /// Give the network the depth channel.
    pub depth: bool,
    /// …and the seen channel (what earlier frames of the episode saw; needs depth).
    pub seen: bool,
    pub conv_channels: Vec<usize>,
    pub hidden: usize,
    /// …and the map channels (the planner's grid around the agent; a planner-backed
    /// action set).
    pub map: bool,
    /// `motions` (the policy drives), `planner_or_turn` (the frontier planner drives, the
    /// policy decides when to look around) or `goal_sector` (the policy chooses where the
    /// planner goes next: ahead, left or right).
    pub actions: ActionSet,
    /// Frames per decision (more than 1 with `goal_sector` only).
    pub decide_every: u32,
}

impl Default for NetConfig {
    fn default() -> Self {
        let a = Arch::default();
        NetConfig {
            obs_width: a.obs.width,
            obs_height: a.obs.height,
            depth: a.obs.depth,
            seen: a.obs.seen,
            map: a.obs.map,
            conv_channels: a.conv_channels,
            hidden: a.hidden,
            actions: a.actions,
            decide_every: a.decide_every,
        }
    }
}

/// Behaviour cloning from the frontier explorer before PPO (0 episodes: off).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BcConfig {
    /// Teacher episodes to record (each `episode_steps` long, spread over the scenes).
    pub episodes: u32,
    pub epochs: usize,
    pub minibatch: usize,
    pub learning_rate: f64,
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig {
            episodes: 0,
            epochs: 8,
            minibatch: 64,
            learning_rate: 1e-3,
        }
    }
}

/// Simulator bridges in other processes to train against instead of embedded simulators
/// (`vantage sim --mode lock-step`, or the Python bridge serving Habitat-Sim with
/// `--lock-step`): one environment per prefix, each bridge serving its own scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExternalConfig {
    /// Service prefixes (empty: the embedded simulator and `scenes`).
    pub prefixes: Vec<String>,
    /// The first answer of each bridge may wait for it to start (a Python interpreter,
    /// Habitat loading its scene), seconds.
    pub first_timeout_s: f64,
    /// Every later answer (a new episode, a frame, a view), seconds.
    pub step_timeout_s: f64,
}

impl Default for ExternalConfig {
    fn default() -> Self {
        ExternalConfig {
            prefixes: Vec::new(),
            first_timeout_s: 60.0,
            step_timeout_s: 10.0,
        }
    }
}

impl ExternalConfig {
    pub fn timeouts(&self) -> crate::bridge_driver::Timeouts {
        crate::bridge_driver::Timeouts {
            first: std::time::Duration::from_secs_f64(self.first_timeout_s),
            step: std::time::Duration::from_secs_f64(self.step_timeout_s),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// `procedural:A..B` (B exclusive), a glTF file, or a comma-separated list of either.
    pub scenes: String,
    /// Environment steps (frames) to train for, over all environments.
    pub steps: u64,
    /// Environments (each a lock-step simulator and a loop over `local::Service`; with
    /// `external.prefixes`, one per bridge).
    pub envs: usize,
    /// Frames per episode (the episode then ends; start poses are seeded).
    pub episode_steps: u32,
    /// Episodes each environment runs per PPO update.
    pub episodes_per_update: u32,
    /// Rendered frame size.
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    /// Write the checkpoint and resume state every this many updates (and at the end).
    pub checkpoint_every: u32,
    /// OpenCV threads (1 keeps SIFT's output independent of scheduling).
    pub opencv_threads: i32,
    pub net: NetConfig,
    pub ppo: PpoConfig,
    pub bc: BcConfig,
    pub episode_rewards: EpisodeRewardConfig,
    /// The reward (`reward.mix`, e.g. `"sift_keyframe+0.5*novelty"` or
    /// `"novelty+colmap+psnr"`) and its terms' settings, as `[reward]` of `vantage run`.
    pub reward: RewardConfig,
    /// The behaviour-cloning teacher.
    pub frontier: FrontierConfig,
    pub external: ExternalConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            scenes: "procedural:0..24".into(),
            steps: 100_000,
            envs: 4,
            episode_steps: 128,
            episodes_per_update: 1,
            width: 128,
            height: 128,
            seed: 0,
            checkpoint_every: 5,
            opencv_threads: 1,
            net: NetConfig::default(),
            ppo: PpoConfig::default(),
            bc: BcConfig::default(),
            episode_rewards: EpisodeRewardConfig::default(),
            reward: RewardConfig {
                mix: "sift_keyframe+0.5*novelty".into(),
                ..RewardConfig::default()
            },
            frontier: FrontierConfig::default(),
            external: ExternalConfig::default(),
        }
    }
}

/// The first version's keys, and where they live now.
const MOVED_TRAIN_KEYS: &[(&str, &str)] = &[
    (
        "reward",
        "reward.mix (`[reward]` holds the mix and its terms' settings)",
    ),
    ("terms.working_width", "reward.sift.working_width"),
    ("terms.max_features", "reward.sift.max_features"),
    ("terms.ratio", "reward.sift.ratio"),
    (
        "terms.ransac_threshold_px",
        "reward.sift.ransac_threshold_px",
    ),
    (
        "terms.",
        "[reward] (terms.keyframe.* is reward.keyframe.*, terms.novelty.* is reward.novelty.*)",
    ),
];

impl Settings for TrainConfig {
    fn moved() -> Vec<(String, String)> {
        let own = MOVED_TRAIN_KEYS
            .iter()
            .map(|(old, new)| (old.to_string(), new.to_string()));
        own.chain(moved_reward_keys("")).collect()
    }
}

impl TrainConfig {
    /// Defaults < `file` < `overrides`.
    pub fn load(file: Option<&std::path::Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        Ok(vantage_runtime::layered::load(None, file, overrides)?.config)
    }

    /// The reward mix (checked by [`TrainConfig::validate`]).
    pub fn mix(&self) -> Result<RewardMix, ConfigError> {
        self.reward
            .parsed_mix(false)
            .map_err(|e| ConfigError::Invalid(e.to_string()))
    }

    /// Per-step rewards are normalised over this many steps (`reward.episode_steps`, or the
    /// episode's length when that is 0).
    pub fn normalise_steps(&self) -> u32 {
        match self.reward.episode_steps {
            0 => self.episode_steps,
            n => n,
        }
    }

    pub fn arch(&self) -> Arch {
        Arch {
            obs: ObsSpec {
                width: self.net.obs_width,
                height: self.net.obs_height,
                depth: self.net.depth,
                seen: self.net.seen,
                map: self.net.map,
                episode_steps: self.episode_steps,
            },
            conv_channels: self.net.conv_channels.clone(),
            hidden: self.net.hidden,
            actions: self.net.actions,
            decide_every: self.net.decide_every,
        }
    }

    /// Frames per update over all environments (decisions: this / `net.decide_every`).
    pub fn batch(&self) -> usize {
        self.envs * self.episodes_per_update as usize * self.episode_steps as usize
    }

    pub fn updates(&self) -> u64 {
        self.steps.div_ceil(self.batch() as u64).max(1)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if self.envs == 0 || self.envs > 64 {
            return bad(format!("envs = {} must be in 1..=64", self.envs));
        }
        if self.episode_steps == 0 || self.episodes_per_update == 0 {
            return bad("episode_steps and episodes_per_update must be > 0".into());
        }
        if self.width < 16 || self.height < 16 {
            return bad(format!(
                "frames of {}x{} are too small (16 px a side at least)",
                self.width, self.height
            ));
        }
        let decisions = self.batch() / self.net.decide_every.max(1) as usize;
        if self.ppo.minibatches == 0 || self.ppo.minibatches > decisions {
            return bad(format!(
                "ppo.minibatches = {} must be in 1..={decisions} (the decisions of an update)",
                self.ppo.minibatches,
            ));
        }
        if self.bc.episodes > 0 && self.net.actions == ActionSet::GoalSector {
            return bad(
                "bc.episodes > 0 with net.actions = \"goal_sector\": the frontier teacher \
                 takes steps, not sectors, so there is nothing to clone; set bc.episodes = 0"
                    .into(),
            );
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every must be > 0".into());
        }
        self.arch()
            .validate()
            .map_err(|e| ConfigError::Invalid(format!("net: {e}")))?;
        self.reward.validate(false)?;
        let x = &self.external;
        if x.prefixes.is_empty() {
            super::scenes::parse_scenes(&self.scenes)
                .map_err(|e| ConfigError::Invalid(format!("scenes: {e}")))?;
        } else {
            if x.prefixes.len() != self.envs {
                return bad(format!(
                    "envs = {} but external.prefixes names {} bridge(s): each environment is \
                     one bridge (`vantage train --external A,B` sets envs to match)",
                    self.envs,
                    x.prefixes.len()
                ));
            }
            if let Some(p) = x.prefixes.iter().find(|p| p.trim().is_empty()) {
                return bad(format!("external.prefixes: {p:?} is empty"));
            }
            let mut seen = std::collections::HashSet::new();
            if let Some(p) = x.prefixes.iter().find(|p| !seen.insert(p.as_str())) {
                return bad(format!(
                    "external.prefixes names {p:?} twice: two environments cannot drive one \
                     bridge"
                ));
            }
            let ok = |t: f64| t.is_finite() && t > 0.0;
            if !ok(x.first_timeout_s) || !ok(x.step_timeout_s) {
                return bad(format!(
                    "external timeouts must be positive seconds (first_timeout_s = {}, \
                     step_timeout_s = {})",
                    x.first_timeout_s, x.step_timeout_s
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_file_equals_the_defaults() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/train.toml");
        let file = TrainConfig::load(Some(&path), &[]).unwrap();
        assert_eq!(file, TrainConfig::default());
        file.validate().unwrap();
    }

    #[test]
    fn bad_settings_name_the_key() {
        let refused = |set: &str, word| {
            vantage_testkit::refused(TrainConfig::load(None, &[set.into()]), &[word])
        };
        refused("ppo.clip_range=0.1", "clip_range");
        let c = TrainConfig::load(None, &["ppo.minibatches=100000".into()]).unwrap();
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("ppo.minibatches"));
        let c = TrainConfig::load(
            None,
            &["external.prefixes=[\"a\", \"b\"]".into(), "envs=3".into()],
        )
        .unwrap();
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("envs = 3") && e.contains("2 bridge"), "{e}");
        let c = TrainConfig::load(
            None,
            &["external.prefixes=[\"a\", \"a\"]".into(), "envs=2".into()],
        )
        .unwrap();
        assert!(c.validate().unwrap_err().to_string().contains("twice"));
        let c = TrainConfig::load(
            None,
            &[
                "external.prefixes=[\"a\"]".into(),
                "envs=1".into(),
                "scenes=\"\"".into(),
            ],
        )
        .unwrap();
        c.validate()
            .expect("scenes are not read with external bridges");
        let c = TrainConfig::load(None, &["reward.mix=\"nov\"".into()]).unwrap();
        assert!(c.validate().unwrap_err().to_string().contains("\"nov\""));
        // the first version's keys name their new place
        refused("reward=\"novelty\"", "reward.mix");
        refused("terms.keyframe.min_inliers=9", "reward.keyframe");
    }
}
