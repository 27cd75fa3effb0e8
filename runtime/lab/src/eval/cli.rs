//! `vantage eval` and `vantage export`.

use super::export::ExportFormat;
use super::{EvalRun, EvalSettings};
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::sync::Arc;
use vantage_runtime::console::{progress_bar, stop_on_signal};
use vantage_runtime::layered::Overrides;
use vantage_sim_bridge::sim::render::Gpu;
use vantage_sim_bridge::sim::SceneSource;

/// What both commands share: who explores where, for how long.
#[derive(clap::Args, Debug, Clone)]
pub struct CaptureArgs {
    /// `random`, `frontier`, `coverage` (the privileged upper bound), or a checkpoint (a
    /// run folder or its policy.json, e.g. policies/goal_sector, optionally with
    /// `@greedy` or `@sampled`).
    #[arg(long)]
    pub agent: String,
    /// A .glb/.gltf room or procedural:SEED.
    #[arg(long, default_value = "procedural:100")]
    pub scene: String,
    /// Control steps (default: the settings' `steps`, 512).
    #[arg(long)]
    pub steps: Option<u32>,
    /// The start pose (and the agent's sampling seed).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub layers: vantage_runtime::layered::LayerArgs,
}

impl CaptureArgs {
    fn settings(&self, extra: &[String]) -> Result<EvalSettings> {
        let mut o = Overrides::new(&self.layers.sets)
            .value("steps", self.steps)
            .into_vec();
        o.extend_from_slice(extra);
        let s = EvalSettings::load(self.layers.config.as_deref(), &o)?;
        s.validate()?;
        Ok(s)
    }

    fn run(&self) -> Result<EvalRun> {
        Ok(EvalRun {
            agent: self.agent.parse()?,
            scene: self.scene.parse::<SceneSource>()?,
            seed: self.seed,
        })
    }
}

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    #[command(flatten)]
    pub capture: CaptureArgs,
    /// Skip the COLMAP pose condition.
    #[arg(long)]
    pub no_colmap: bool,
    /// Learned agents act greedily instead of sampling.
    #[arg(long)]
    pub greedy: bool,
    /// Report folder: result.json, renders/, trajectory.png (and colmap/ workspace).
    #[arg(long, short, default_value = "eval-report")]
    pub out: PathBuf,
    /// Print the effective settings as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Evaluate against the simulator a bridge serves under this service prefix, in
    /// lock-step (`vantage sim --mode lock-step --prefix P`, or the Python bridge with Habitat:
    /// `python -m vantage_bridge --sim habitat --lock-step --prefix P`) instead of the
    /// embedded one; `--scene` is then the bridge's. Scene views are drawn by the bridge
    /// at navigable poses; no observed masks, no completion, no COLMAP (see
    /// `eval::external`).
    #[arg(long, value_name = "PREFIX")]
    pub external: Option<String>,
    /// The scored run in Rerun, written when it is scored (see `eval::record`).
    #[command(flatten)]
    pub record: vantage_record::RecordArgs,
}

fn eval_external(
    prefix: &str,
    run: &EvalRun,
    settings: &EvalSettings,
    out: &std::path::Path,
) -> Result<()> {
    eprintln!(
        "evaluating {} against the bridge on {prefix:?} (seed {}, {} steps, {} map iterations \
         per step + {} at 1/{} size, {} scene views the bridge draws)",
        run.agent.label(),
        run.seed,
        settings.steps,
        settings.map.iterations_per_step,
        settings.map.final_iterations,
        settings.map.downsample,
        settings.scene_views,
    );
    let r = super::external::evaluate_external(
        prefix,
        run,
        settings,
        super::external::Timeouts::default(),
    )?;
    let path = out.join("result.json");
    vantage_runtime::files::write_atomic(&path, serde_json::to_string_pretty(&r)?.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    println!(
        "{:<22} {:>9} {:>9} {:>9} {:>11} {:>11}",
        "agent", "keyframes", "path m", "collided", "traj PSNR", "scene PSNR"
    );
    println!(
        "{:<22} {:>9} {:>9.2} {:>9} {:>11.2} {:>11.2}",
        r.agent, r.keyframes, r.path_length_m, r.collisions, r.trajectory.psnr_db, r.scene.psnr_db
    );
    println!("result: {}", path.display());
    Ok(())
}

pub fn eval(args: EvalArgs) -> Result<()> {
    let mut extra = Vec::new();
    if args.no_colmap {
        extra.push("colmap.run=false".to_string());
    }
    if args.greedy {
        extra.push("greedy=true".to_string());
    }
    let settings = args.capture.settings(&extra)?;
    if args.print_config {
        print!("{}", toml::to_string_pretty(&settings)?);
        return Ok(());
    }
    let run = args.capture.run()?;
    if let Some(prefix) = &args.external {
        return eval_external(prefix, &run, &settings, &args.out);
    }
    let gpu = Arc::new(Gpu::new()?);
    eprintln!(
        "evaluating {} on {} (seed {}, {} steps, {} map iterations per step + {} at 1/{} size){}",
        run.agent.label(),
        run.scene,
        run.seed,
        settings.steps,
        settings.map.iterations_per_step,
        settings.map.final_iterations,
        settings.map.downsample,
        if settings.colmap.run {
            ", ground-truth and COLMAP poses"
        } else {
            ", ground-truth poses"
        }
    );
    let workspace = args.out.join("colmap");
    if workspace.exists() {
        std::fs::remove_dir_all(&workspace)
            .with_context(|| format!("clearing {}", workspace.display()))?;
    }
    // opened first: a refused flag costs nothing
    let recording = args.record.open("eval")?;
    let e = super::evaluate(gpu, &run, &settings, Some(&workspace))?;
    super::report::write(&args.out, &e)?;
    if let Some(r) = &recording {
        super::record::log(r, &e);
    }
    let r = &e.result;
    println!(
        "{:<22} {:>9} {:>10} {:>9} {:>9} {:>10} {:>11} {:>9} {:>13}",
        "agent",
        "keyframes",
        "completion",
        "path m",
        "collided",
        "traj PSNR",
        "scene PSNR",
        "observed",
        "observed PSNR"
    );
    let row = |name: &str, c: &super::ConditionResult| {
        println!(
            "{:<22} {:>9} {:>10.3} {:>9.2} {:>9} {:>10.2} {:>11.2} {:>9.3} {:>13}",
            name,
            c.keyframes,
            r.completion,
            r.path_length_m,
            r.collisions,
            c.trajectory.psnr_db,
            c.scene.psnr_db,
            c.scene.observed_fraction,
            c.scene
                .observed_psnr_db
                .map_or("–".into(), |p| format!("{p:.2}"))
        )
    };
    row(&r.agent, &r.ground_truth);
    if let Some(c) = &r.colmap {
        row(&format!("{} (COLMAP)", r.agent), &c.map);
        println!(
            "COLMAP: {}/{} frames registered ({:.0} %), {} mapped keyframes, pose error {:.3} m / {:.2}°",
            c.registered,
            c.frames,
            100.0 * c.registration_rate,
            c.mapped_registered,
            c.centre_error_m,
            c.rotation_error_deg,
        );
    }
    println!("report: {}", args.out.display());
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    #[command(flatten)]
    pub capture: CaptureArgs,
    #[arg(long, value_enum)]
    pub format: ExportFormat,
    /// Output folder (images/ and the model or transforms.json).
    #[arg(long, short)]
    pub out: PathBuf,
}

pub fn export(args: ExportArgs) -> Result<()> {
    let settings = args.capture.settings(&[])?;
    let run = args.capture.run()?;
    let frames = super::capture_keyframes(&run, &settings)?;
    super::export::export(&args.out, &frames, args.format)?;
    println!(
        "{} keyframes of {} on {} exported as {:?} to {}",
        frames.len(),
        run.agent.label(),
        run.scene,
        args.format,
        args.out.display()
    );
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct ExperimentArgs {
    /// The matrix and its budgets (e.g. experiments/v2.toml).
    #[arg(long, short)]
    pub config: PathBuf,
    /// Override one setting, e.g. `--set settings.steps=64`. Repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Only rewrite the report from the results file.
    #[arg(long)]
    pub report_only: bool,
    /// Run only cell i of every N (`K/N`): start N of these, one per core, on the same
    /// results file.
    #[arg(long, default_value = "0/1")]
    pub worker: super::experiment::Worker,
    /// A minutes-long check of the whole pipeline on this matrix: its first seed, the first
    /// scene of each group, 64 steps, 8 scene views, no COLMAP; results, report and runs
    /// go under `--quick-out` instead of the config's paths.
    #[arg(long)]
    pub quick: bool,
    #[arg(long, default_value = "target/experiment-quick")]
    pub quick_out: PathBuf,
}

pub fn experiment(args: ExperimentArgs) -> Result<()> {
    let mut config = super::experiment::ExperimentConfig::load(&args.config, &args.sets)?;
    if args.quick {
        config = config.quick(&args.quick_out);
    }
    if args.report_only {
        let rows = super::experiment::read_rows(&config.results)?;
        super::results::write(&config, &rows)?;
        println!(
            "{} written from {} rows",
            config.report.display(),
            rows.len()
        );
        return Ok(());
    }
    let stop = stop_on_signal().context("installing the Ctrl-C handler")?;
    let bar = progress_bar("runs");
    let summary = super::experiment::run_worker(&config, args.worker, &stop, &bar)?;
    bar.finish();
    // the report is written from every row there is, this worker's and the others'
    super::results::write(&config, &super::experiment::read_rows(&config.results)?)?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    println!(
        "results: {}; report: {}",
        config.results.display(),
        config.report.display()
    );
    if summary.interrupted {
        println!("interrupted after the last finished run: run the same command to continue");
    }
    Ok(())
}
