//! The runtime's configuration: every knob of `vantage run` in one TOML file, with
//! command-line overrides applied on top (`--set section.key=value`, or the named flags).

use crate::agents::learned::Choice;
use crate::agents::{AgentOptions, AgentSpec, FrontierConfig, Policy};
use crate::onboard::LoopSettings;
use crate::reward::keyframe::{KeyframeConfig, SiftKeyframeScorer};
use crate::reward::mix::{RewardMix, StepTerm};
use crate::reward::novelty::{NoveltyConfig, NoveltyScorer};
use crate::reward::progress::ProgressScorer;
use crate::reward::sift::SiftConfig;
use crate::reward::sift_matches::SiftMatchesScorer;
use crate::reward::surface::{SurfaceConfig, SurfaceScorer};
use crate::reward::weighted::Weighted;
use crate::reward::{RewardError, Scorer};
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
    /// Frontier exploration, then close-up views of every surface.
    Closeup,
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

/// `[reward]`: what the per-step reward is and how its terms are set — one type for
/// `vantage run`, `vantage eval` and `vantage train`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// A `+` mix of `[weight*]term` ([`RewardMix`]): per step `sift_keyframe`,
    /// `sift_matches`, `novelty`, `progress`, `surface`; at episode end (`vantage train` only)
    /// `colmap`, `psnr`.
    pub mix: String,
    /// Per-step rewards are scaled so an episode this long sums to about 1.0 under the
    /// reference random walk. 0: raw rewards (each in [0, 1] per step) in `vantage run` and
    /// `vantage eval`; the episode length in `vantage train`.
    pub episode_steps: u32,
    pub sift: SiftConfig,
    pub keyframe: KeyframeConfig,
    pub novelty: NoveltyConfig,
    pub surface: SurfaceConfig,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            mix: "sift_keyframe".into(),
            episode_steps: 0,
            sift: SiftConfig::default(),
            keyframe: KeyframeConfig::default(),
            novelty: NoveltyConfig::default(),
            surface: SurfaceConfig::default(),
        }
    }
}

/// Where the settings of the first version moved (`reward.kind` and friends); the loader
/// names the new place instead of calling them unknown. [`moved_reward_keys`] places them
/// under a settings type's `[reward]`.
const MOVED_REWARD_KEYS: &[(&str, &str)] = &[
    (
        "reward.kind",
        "reward.mix (e.g. \"sift_keyframe+0.5*novelty\")",
    ),
    (
        "reward.weights.sift_keyframe",
        "a weight in reward.mix (\"1.0*sift_keyframe\")",
    ),
    (
        "reward.weights.novelty",
        "a weight in reward.mix (\"0.5*novelty\")",
    ),
    ("reward.working_width", "reward.sift.working_width"),
    ("reward.max_features", "reward.sift.max_features"),
    ("reward.ratio", "reward.sift.ratio"),
    (
        "reward.ransac_threshold_px",
        "reward.sift.ransac_threshold_px",
    ),
];

/// [`MOVED_REWARD_KEYS`] for a `[reward]` that sits under `prefix` (`""` for `vantage run`,
/// `"settings."` in an experiment file).
pub fn moved_reward_keys(prefix: &str) -> Vec<(String, String)> {
    MOVED_REWARD_KEYS
        .iter()
        .map(|(old, new)| {
            (
                format!("{prefix}{old}"),
                new.replace("reward.", &format!("{prefix}reward.")),
            )
        })
        .collect()
}

impl RewardConfig {
    /// The parsed mix; `per_step_only` refuses episode-end terms (the onboard loop cannot
    /// run COLMAP or fit a map at the end of a tick).
    pub fn parsed_mix(&self, per_step_only: bool) -> Result<RewardMix, RewardError> {
        let mix = RewardMix::parse(&self.mix).map_err(RewardError::Mix)?;
        if per_step_only && !mix.episode.is_empty() {
            return Err(RewardError::Mix(format!(
                "{:?} has episode-end terms (colmap, psnr): only `vantage train` scores them; \
                 the loop takes per-step terms (sift_keyframe, sift_matches, novelty, progress, surface)",
                self.mix
            )));
        }
        Ok(mix)
    }

    /// The per-step scorer of the mix, normalised by `self.episode_steps`; episode-end terms
    /// are refused.
    pub fn make_scorer(&self) -> Result<Box<dyn Scorer>, RewardError> {
        self.scorer(&self.parsed_mix(true)?, self.episode_steps)
    }

    /// The per-step scorer of `mix`: each weighted term normalised so a reference episode of
    /// `episode_steps` sums to about 1 (0: raw). A mix whose episode terms need keyframes
    /// but that scores none per step gets `sift_keyframe` at weight 0 to select them.
    pub fn scorer(
        &self,
        mix: &RewardMix,
        episode_steps: u32,
    ) -> Result<Box<dyn Scorer>, RewardError> {
        let keyframe = || -> Result<Box<dyn Scorer>, RewardError> {
            Ok(Box::new(SiftKeyframeScorer::new(self.sift, self.keyframe)?))
        };
        let mut terms: Vec<(f32, Box<dyn Scorer>)> = Vec::new();
        for &(w, t) in &mix.step {
            let s: Box<dyn Scorer> = match t {
                StepTerm::SiftKeyframe => keyframe()?,
                StepTerm::SiftMatches => Box::new(SiftMatchesScorer::new(self.sift)?),
                StepTerm::Novelty => Box::new(NoveltyScorer::new(self.novelty)),
                StepTerm::Progress => Box::new(ProgressScorer::default()),
                StepTerm::Surface => Box::new(SurfaceScorer::new(self.surface)),
            };
            terms.push((w, s));
        }
        let selects_keyframes = mix.step.iter().any(|(_, t)| *t == StepTerm::SiftKeyframe);
        if !mix.episode.is_empty() && !selects_keyframes {
            terms.push((0.0, keyframe()?));
        }
        Ok(Box::new(Weighted::new(terms, episode_steps)))
    }

    /// The mix (`per_step_only`: as [`RewardConfig::parsed_mix`]) and the range of every
    /// term setting.
    pub fn validate(&self, per_step_only: bool) -> Result<(), ConfigError> {
        self.parsed_mix(per_step_only)
            .map_err(|e| ConfigError::Invalid(e.to_string()))?;
        let bad = |m: &str| Err(ConfigError::Invalid(m.into()));
        let k = &self.keyframe;
        let valid = k.overlap_threshold > 0.0
            && k.overlap_threshold <= 1.0
            && 0.0 < k.band_low
            && k.band_low <= k.band_high
            && k.band_high < 1.0;
        if !valid {
            return bad(
                "reward.keyframe: overlap_threshold in (0, 1] and 0 < band_low <= band_high < 1",
            );
        }
        if self.novelty.capacity == 0 || self.novelty.capacity > 65_536 {
            return bad("reward.novelty.capacity must be in 1..=65536");
        }
        self.surface.validate().map_err(ConfigError::Invalid)?;
        let s = &self.sift;
        let positive = s.ransac_threshold_px.is_finite() && s.ransac_threshold_px > 0.0;
        if !(s.ratio > 0.0 && s.ratio <= 1.0) || s.max_features < 0 || !positive {
            return bad(
                "reward.sift: ratio in (0, 1], max_features >= 0 (0 = all), ransac_threshold_px > 0",
            );
        }
        Ok(())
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
    /// Build the 3DGS map from the keyframes (false: only log their poses); `vantage run
    /// --output` writes it as `map.ply`.
    pub map: bool,
    /// Keyframes are box-downsampled by this factor before mapping (1–8).
    pub downsample: u32,
    /// Gaussians the map may hold.
    pub capacity: usize,
    /// Optimisation steps after each keyframe (the mapper also optimises while idle).
    pub iterations_per_keyframe: u32,
    /// Threads the CPU mapper shares its tiles among; 0 = every core but one (at least
    /// one), leaving the loop and the camera source a core. The map does not depend on it.
    pub threads: usize,
}

impl Default for MapperConfig {
    fn default() -> Self {
        MapperConfig {
            enabled: true,
            buffer: 8,
            nice: 10,
            map: true,
            downsample: 2,
            capacity: 60_000,
            iterations_per_keyframe: 20,
            threads: 0,
        }
    }
}

impl MapperConfig {
    /// `threads`, with 0 resolved to every core but one (at least one).
    pub fn mapper_threads(&self) -> vantage_recon::cpu::Threads {
        use vantage_recon::cpu::Threads;
        Threads::new(self.threads)
            .unwrap_or_else(|| Threads::new(Threads::all().get() - 1).unwrap_or(Threads::ONE))
    }

    /// The 3DGS mapper these settings describe.
    pub fn splat_sink(&self) -> crate::keyframes::splat::SplatMapperSink {
        crate::keyframes::splat::SplatMapperSink::new(
            vantage_recon::mapper::MapperConfig {
                capacity: self.capacity,
                iterations_per_keyframe: self.iterations_per_keyframe,
                threads: self.mapper_threads(),
                ..Default::default()
            },
            self.downsample,
        )
    }

    /// The keyframe sink these settings ask for: the 3DGS mapper or a pose log.
    pub fn sink(&self) -> Box<dyn crate::keyframes::consumer::KeyframeSink> {
        if self.map {
            Box::new(self.splat_sink())
        } else {
            Box::new(crate::keyframes::consumer::PoseLog::default())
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
    /// OpenCV's worker threads for this process (SIFT; 0 = OpenCV's default, one per core).
    /// One by default: the tick shares the cores with the simulator and the mapper, and a tick
    /// that waits on a preempted OpenCV worker misses its deadline (docs/reliability.md).
    pub opencv_threads: i32,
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
            opencv_threads: 1,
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

impl crate::layered::Settings for RunConfig {
    fn moved() -> Vec<(String, String)> {
        moved_reward_keys("")
    }
}

impl RunConfig {
    /// Defaults < `system` < `file` < `overrides` ([`crate::layered::load`]), validated.
    pub fn load(
        system: Option<&Path>,
        file: Option<&Path>,
        overrides: &[String],
    ) -> Result<crate::layered::Layered<RunConfig>, ConfigError> {
        let l = crate::layered::load::<RunConfig>(system, file, overrides)?;
        l.config.validate()?;
        Ok(l)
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
        if !(0..=256).contains(&self.opencv_threads) {
            return bad(format!(
                "opencv_threads = {} must be in 0..=256 (0 = OpenCV's default, one per core)",
                self.opencv_threads
            ));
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
        if !(1..=8).contains(&self.mapper.downsample) || self.mapper.capacity == 0 {
            return bad(format!(
                "mapper.downsample = {} must be in 1..=8 and mapper.capacity = {} at least 1",
                self.mapper.downsample, self.mapper.capacity
            ));
        }
        if self.mapper.threads > 1024 {
            return bad(format!(
                "mapper.threads = {} must be in 0..=1024 (0 = every core but one)",
                self.mapper.threads
            ));
        }
        self.reward.validate(true)?;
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
            return bad("policy.kind = \"learned\" needs policy.checkpoint (a run folder or its policy.json), e.g. --set policy.checkpoint=policies/goal_sector".into());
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
            PolicyKind::Closeup => AgentSpec::Closeup,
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

    pub fn make_scorer(&self) -> Result<Box<dyn Scorer>, RewardError> {
        self.reward.make_scorer()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(file: Option<&Path>, overrides: &[String]) -> Result<RunConfig, ConfigError> {
        Ok(RunConfig::load(None, file, overrides)?.config)
    }

    #[test]
    fn moved_reward_keys_follow_their_section() {
        let moved = moved_reward_keys("settings.");
        let place = |k: &str| moved.iter().find(|(o, _)| o == k).map(|(_, n)| n.clone());
        assert_eq!(
            place("settings.reward.ratio").as_deref(),
            Some("settings.reward.sift.ratio")
        );
        assert!(place("settings.reward.kind")
            .unwrap()
            .starts_with("settings.reward.mix"));
        assert!(place("reward.ratio").is_none());
    }

    #[test]
    fn defaults_round_trip_through_toml() {
        let c = RunConfig::default();
        let back: RunConfig = toml::from_str(&c.to_toml()).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn the_documented_example_is_exactly_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/vantage.toml");
        assert_eq!(load(Some(&path), &[]).unwrap(), RunConfig::default());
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
        let c = load(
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
    fn the_onboard_mapper_leaves_the_loop_a_core_unless_told() {
        let mut m = MapperConfig::default();
        let all = vantage_recon::cpu::Threads::all().get();
        assert_eq!(m.mapper_threads().get(), (all - 1).max(1));
        m.threads = 3;
        assert_eq!(m.mapper_threads().get(), 3);
        assert_eq!(m.splat_sink().mapper.config.threads.get(), 3);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_clear_errors() {
        let e = load(None, &["rate_hzz=3".into()]).unwrap_err().to_string();
        assert!(e.contains("rate_hzz"), "{e}");
        let e = load(None, &["policy.kind=teleport".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("teleport") && e.contains("frontier"), "{e}");
        let e = load(None, &["rate_hz=0".into()]).unwrap_err().to_string();
        assert!(e.contains("rate_hz"), "{e}");
        vantage_testkit::refused(
            load(None, &["opencv_threads=-1".into()]),
            &["opencv_threads = -1"],
        );
        vantage_testkit::refused(
            load(None, &["mapper.threads=5000".into()]),
            &["mapper.threads = 5000", "every core but one"],
        );
        let e = load(None, &["novalue".into()]).unwrap_err().to_string();
        assert!(e.contains("section.key=value"), "{e}");
        vantage_testkit::refused(
            load(Some(Path::new("/nonexistent/run.toml")), &[]),
            &["/nonexistent/run.toml"],
        );
    }
}
