//! `vantage run`: the onboard loop in real time against whatever publishes on the camera
//! service (a robot's camera driver, or `vantage sim`).

use anyhow::{Context, Result};
use std::path::PathBuf;
use vantage_runtime::config::RunConfig;
use vantage_runtime::console::stop_on_signal;
use vantage_runtime::files::write_atomic;
use vantage_runtime::keyframes::splat::SplatMapperSink;
use vantage_runtime::layered::Overrides;

#[derive(clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub layers: vantage_runtime::layered::LayerArgs,
    /// Loop rate, Hz (rate_hz).
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// Run this long, seconds; 0 = until Ctrl-C (seconds).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Service prefix shared with the camera source (prefix).
    #[arg(long)]
    pub prefix: Option<String>,
    /// random | scripted | frontier (policy.kind).
    #[arg(long)]
    pub policy: Option<String>,
    /// Seed of the random policy (policy.seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Write summary.json, latency.txt and (with mapper.map) map.ply here at the end.
    #[arg(long, short)]
    pub output: Option<PathBuf>,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    #[command(flatten)]
    pub record: vantage_record::RecordArgs,
}

impl RunArgs {
    /// Named flags become `--set` overrides, applied after the file and the `--set`s.
    fn overrides(&self) -> Vec<String> {
        Overrides::new(&self.layers.sets)
            .value("rate_hz", self.rate_hz)
            .value("seconds", self.seconds)
            .string("prefix", self.prefix.as_deref())
            .string("policy.kind", self.policy.as_deref())
            .value("policy.seed", self.seed)
            .into_vec()
    }
}

pub fn run(args: RunArgs) -> Result<()> {
    let system = vantage_runtime::layered::system_config()?;
    let config = RunConfig::load(
        system.as_deref(),
        args.layers.config.as_deref(),
        &args.overrides(),
    )?
    .config;
    if args.print_config {
        print!("{}", config.to_toml());
        return Ok(());
    }
    if let Some(dir) = &args.output {
        // what a killed earlier run over this folder left half-written
        let stale = vantage_runtime::files::remove_stale_temps(dir);
        if stale > 0 {
            tracing::info!(
                "removed {stale} temp files of killed writers from {}",
                dir.display()
            );
        }
    }
    let stop = stop_on_signal().context("installing the SIGINT/SIGTERM handler")?;
    tracing::info!(
        "loop at {} Hz on {:?}, policy {:?}, reward {:?}",
        config.rate_hz,
        config.names().frames,
        config.policy.kind,
        config.reward.mix
    );
    let mut recorder =
        vantage_record::RunRecorder::start(&args.record, "run", config.width, config.height)?;
    let sink = match &recorder {
        Some(r) => r.wrap_sink(config.mapper.sink()),
        None => config.mapper.sink(),
    };
    let mut summary = vantage_runtime::run::run_real_time::<iceoryx2::prelude::ipc::Service>(
        &config,
        Some(sink),
        &stop,
        std::io::IsTerminal::is_terminal(&std::io::stderr()),
        recorder.as_mut().and_then(|r| r.tap()),
        |_, _| {},
    )?;
    let viewer = recorder.map(|r| {
        let map = summary.sink.as_mut().and_then(|k| k.mapper());
        r.finish(summary.counters.ticks, &summary.trajectory, map)
    });
    let text = summary.text();
    println!("{text}");
    if let Some(dir) = &args.output {
        let mut json = summary.json(&config);
        json["rerun"] = serde_json::to_value(viewer)?;
        let json = serde_json::to_string_pretty(&json)?;
        write_atomic(&dir.join("summary.json"), json.as_bytes())?;
        write_atomic(&dir.join("latency.txt"), text.as_bytes())?;
        let map = summary
            .sink
            .as_ref()
            .and_then(|s| s.as_any().downcast_ref::<SplatMapperSink>());
        if let Some(map) = map {
            let ply = vantage_recon::ply::write(&map.mapper.gaussians);
            write_atomic(&dir.join("map.ply"), &ply)?;
            println!(
                "map: {} Gaussians from {} keyframes",
                map.mapper.gaussians.len(),
                map.cameras.len()
            );
        }
        println!("report written to {}", dir.display());
    }
    Ok(())
}
