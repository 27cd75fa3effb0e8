//! `vantage train`: flags over the TOML settings, a progress bar, Ctrl-C keeps completed
//! updates (checkpoint, log, curves), and resume from the run folder.

use super::config::TrainConfig;
use super::Trainer;
use anyhow::{Context, Result};
use std::path::PathBuf;
use vantage_runtime::console::{progress_bar, stop_on_signal};
use vantage_runtime::layered::Overrides;

#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    pub layers: vantage_runtime::layered::LayerArgs,
    /// Reward: a term or a `+` mix of `[weight*]term` (sift_keyframe, sift_matches, novelty,
    /// progress, colmap, psnr), e.g. "sift_keyframe+0.5*novelty".
    #[arg(long)]
    pub reward: Option<String>,
    /// Start from this checkpoint's weights (a run folder or its policy.json).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// procedural:A..B (end exclusive), scene files, comma-separated.
    #[arg(long)]
    pub scenes: Option<String>,
    /// Train against simulator bridges in other processes instead of the embedded
    /// simulator: service prefixes, comma-separated, one environment each (sets --envs),
    /// each served in lock-step by `vantage sim --mode lock-step --prefix P` or
    /// `python -m vantage_bridge --sim habitat --lock-step --prefix P`. --scenes is not read.
    #[arg(long, value_name = "PREFIX[,PREFIX…]", conflicts_with = "scenes")]
    pub external: Option<String>,
    /// Environment steps to train for (all environments together).
    #[arg(long)]
    pub steps: Option<u64>,
    #[arg(long)]
    pub envs: Option<usize>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Behaviour-cloning episodes from the frontier explorer before PPO (bc.episodes).
    #[arg(long)]
    pub bc_episodes: Option<u32>,
    /// The run folder: config.toml, log.jsonl/csv, policy.*, curves.png, resume state.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Continue the run in --out (its saved settings; --steps may raise the budget).
    #[arg(long)]
    pub resume: bool,
    /// Print the effective settings as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Environment 0's ticks and every update's figures in Rerun.
    #[command(flatten)]
    pub record: vantage_record::RecordArgs,
}

impl TrainArgs {
    fn overrides(&self) -> Vec<String> {
        let prefixes: Option<Vec<toml::Value>> = self.external.as_ref().map(|v| {
            v.split(',')
                .map(|p| toml::Value::String(p.trim().to_string()))
                .collect()
        });
        // one environment per external bridge unless --envs says otherwise
        let envs = self.envs.or(prefixes.as_ref().map(Vec::len));
        Overrides::new(&self.layers.sets)
            .string("reward.mix", self.reward.as_deref())
            .string("scenes", self.scenes.as_deref())
            .value("steps", self.steps)
            .toml("external.prefixes", prefixes.map(toml::Value::Array))
            .value("envs", envs)
            .value("seed", self.seed)
            .value("bc.episodes", self.bc_episodes)
            .into_vec()
    }
}

pub fn run(args: TrainArgs) -> Result<()> {
    let mut config = TrainConfig::load(args.layers.config.as_deref(), &args.overrides())?;
    if args.resume && args.steps.is_none() {
        // keep the saved run's budget (and so its learning-rate schedule)
        config.steps = 0;
    }
    config.validate()?;
    if args.print_config {
        print!("{}", toml::to_string_pretty(&config)?);
        return Ok(());
    }
    let stop = stop_on_signal().context("installing the Ctrl-C handler")?;
    let recorder =
        vantage_record::RunRecorder::start(&args.record, "train", config.width, config.height)?;
    let mut trainer = Trainer::open_recorded(
        config,
        &args.out,
        args.init.as_deref(),
        args.resume,
        recorder,
    )
    .with_context(|| format!("opening the run in {}", args.out.display()))?;
    let c = &trainer.config;
    eprintln!(
        "training {:?} on {} ({} envs, {} steps/episode, batch {}, {} updates, {} parameters) → {}",
        c.reward.mix,
        trainer.source(),
        c.envs,
        c.episode_steps,
        c.batch(),
        c.updates(),
        trainer.net.arch.param_count(),
        args.out.display()
    );
    let bar = progress_bar("steps");
    let summary = trainer.run(&stop, &bar)?;
    bar.finish();
    if let Some(stats) = trainer.finish_recording() {
        eprintln!(
            "recording: {} ticks of environment 0 logged, {} dropped",
            stats.records, stats.dropped
        );
    }
    println!("{}", serde_json::to_string_pretty(&summary)?);
    if summary.interrupted {
        println!(
            "interrupted: completed updates are saved; continue with `vantage train --out {} --resume`",
            args.out.display()
        );
    }
    Ok(())
}
