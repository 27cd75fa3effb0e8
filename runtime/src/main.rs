//! `vantage`: the command-line edge of the runtime.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use vantage_runtime::report::write_atomic;
use vantage_sim_bridge::server::{BridgeConfig, BridgeServer, Mode};
use vantage_sim_bridge::sim::{agent::camera_pose, SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::ServiceNames;

#[derive(Parser)]
#[command(
    name = "vantage",
    version,
    about = "Steer a robot's camera for the best live 3D Gaussian Splatting reconstruction"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum SimMode {
    /// One frame per action (training, evaluation).
    LockStep,
    /// Frames at the camera rate while primitives execute at fixed speeds.
    RealTime,
}

#[derive(Subcommand)]
enum Command {
    /// Run the embedded simulator as a camera source over iceoryx2 (ipc).
    Sim {
        /// A .glb/.gltf file or procedural:SEED.
        #[arg(long, default_value = "procedural:0")]
        scene: String,
        #[arg(long, value_enum, default_value_t = SimMode::RealTime)]
        mode: SimMode,
        /// Service prefix; the frames go to <prefix>/camera/frames.
        #[arg(long, default_value = "vantage")]
        prefix: String,
        #[arg(long, default_value_t = 256)]
        width: u32,
        #[arg(long, default_value_t = 256)]
        height: u32,
        /// Seed of the start pose.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Camera rate in real-time mode, Hz.
        #[arg(long, default_value_t = 10.0)]
        camera_hz: f32,
        /// Forward speed in real-time mode, m/s.
        #[arg(long, default_value_t = 0.5)]
        linear_mps: f32,
        /// Turn speed in real-time mode, degrees/s.
        #[arg(long, default_value_t = 45.0)]
        angular_dps: f32,
        /// Leave the depth plane out of the frames.
        #[arg(long)]
        no_depth: bool,
        /// Render at N× the size and box-filter down (anti-aliased frames, as a camera's;
        /// 1 = point-sampled, what the committed policies were trained on).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=8))]
        supersample: u32,
    },
    /// Render one view of a scene to PNG (ground truth at any pose).
    Render {
        #[arg(long, default_value = "procedural:0")]
        scene: String,
        /// Camera position and heading, "x,y,z,yaw_deg" (world metres, y up; yaw 0 looks
        /// along −z, positive turns left). Default: the seeded start pose.
        #[arg(long)]
        pose: Option<String>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 256)]
        width: u32,
        #[arg(long, default_value_t = 256)]
        height: u32,
        /// Output PNG.
        #[arg(short, long, default_value = "render.png")]
        output: PathBuf,
    },
    /// The README's main command: the fixed-rate loop against the embedded simulator.
    Demo(vantage_runtime::demo::DemoArgs),
    /// The onboard loop against whatever publishes on the camera service (a robot's camera
    /// driver, or `vantage sim`). Settings: built-in defaults < --config FILE < flags.
    Run(RunArgs),
    /// Train the policy with PPO through the loop, against embedded simulators in
    /// lock-step. Settings: defaults < --config FILE < --set < flags.
    Train(vantage_runtime::train::cli::TrainArgs),
    /// Overlay the learning curves of training runs in one PNG.
    Curves {
        /// Run folders (each with its log.jsonl). Repeatable.
        #[arg(long = "run", required = true)]
        runs: Vec<PathBuf>,
        #[arg(short, long, default_value = "curves.png")]
        output: PathBuf,
    },
    /// Evaluate an agent (protocol of design.md): explore for --steps, fit the 3DGS map
    /// to the keyframes, score PSNR/SSIM at held-out poses with ground-truth and COLMAP
    /// poses. Writes result.json, renders and the trajectory to --out.
    Eval(vantage_runtime::eval::cli::EvalArgs),
    /// Capture as `eval` does and export the keyframes for other reconstruction systems
    /// (COLMAP text model, or nerfstudio/Instant-NGP transforms.json).
    Export(vantage_runtime::eval::cli::ExportArgs),
    /// The evaluation matrix (agents × scenes × seeds × pose conditions), resumable; appends
    /// each run to a JSONL and writes the Markdown report (docs/results.md).
    Experiment(vantage_runtime::eval::cli::ExperimentArgs),
    /// Preflight on the robot: GPU adapter, Vulkan loader, /dev/shm against what the
    /// services preallocate, iceoryx2 stale resources, OpenCV, clock, real-time
    /// permission, the config and the policy checkpoint. Exit status 1 when one fails.
    Doctor(ConfigArgs),
    /// The effective configuration.
    Config {
        #[command(subcommand)]
        which: ConfigWhich,
    },
    /// Benchmarks: print a table, write JSON.
    Bench {
        #[command(subcommand)]
        which: BenchWhich,
    },
}

#[derive(Subcommand)]
enum ConfigWhich {
    /// Every key with its value and where it came from (default, system file, --config, --set).
    Show(ConfigArgs),
}

/// The configuration layers `vantage run` reads: defaults < $VANTAGE_CONFIG or
/// /etc/vantage/config.toml < --config < --set.
#[derive(clap::Args)]
struct ConfigArgs {
    #[arg(long, short)]
    config: Option<PathBuf>,
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
}

impl ConfigArgs {
    fn load(&self) -> Result<vantage_runtime::layered::Layered> {
        let system = vantage_runtime::layered::system_config()?;
        Ok(vantage_runtime::layered::load(
            system.as_deref(),
            self.config.as_deref(),
            &self.sets,
        )?)
    }
}

#[derive(Subcommand)]
enum BenchWhich {
    /// SIFT detect + match at 128², 256², 640×480, OpenCV single-threaded and default.
    Sift {
        /// Timed repetitions per row.
        #[arg(long, default_value_t = 30)]
        repetitions: usize,
        /// Three repetitions: checks that the benchmark runs (CI), times mean little.
        #[arg(long)]
        quick: bool,
        /// JSON output.
        #[arg(short, long, default_value = "bench-sift.json")]
        output: PathBuf,
    },
    /// Mapper iterations/s and keyframe integration, CPU reference and GPU kernels.
    Mapper {
        /// Timed iterations per row.
        #[arg(long, default_value_t = 5)]
        iterations: usize,
        /// One small row, one iteration: checks that the benchmark runs (CI).
        #[arg(long)]
        quick: bool,
        /// Leave out the GPU rows.
        #[arg(long)]
        no_gpu: bool,
        /// SH degrees of the map's colour (0-3), each a set of rows: `--sh-degrees 0,3`
        /// compares view-independent colour with 3DGS's degree 3 in the same run.
        #[arg(long, value_delimiter = ',', default_value = "0")]
        sh_degrees: Vec<u32>,
        #[arg(short, long, default_value = "bench-mapper.json")]
        output: PathBuf,
    },
    /// Frame transport between processes: iceoryx2 ipc vs a Unix socket vs a crossbeam
    /// channel (threads), 64 B to 4 MiB, payload untouched and touched; ratio to iceoryx2.
    Transport {
        /// Ping-pongs per size (a quarter of it for ≥ 1 MiB).
        #[arg(long, default_value_t = 2000)]
        iterations: usize,
        /// Two sizes, few iterations: checks that the benchmark runs (CI).
        #[arg(long)]
        quick: bool,
        #[arg(short, long, default_value = "bench-transport.json")]
        output: PathBuf,
    },
    /// The loop in real time against `vantage sim` over ipc at 128², 256², 640×480 and
    /// 10/30/60 Hz, mapper off and on: stage latencies, timestamp-to-action, deadline misses.
    Loop {
        /// Seconds per row.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// 128² at 10 Hz for 1.5 s, mapper off and on: checks that the benchmark runs (CI).
        #[arg(long)]
        quick: bool,
        #[arg(short, long, default_value = "bench-loop.json")]
        output: PathBuf,
    },
    /// Resident memory of the loop (and the simulator) over a long real-time run, mapper off
    /// and on: samples, peak, and the slope after warm-up (flat = no leak); JSON and PNG.
    Memory {
        /// Minutes per run.
        #[arg(long, default_value_t = 10.0)]
        minutes: f64,
        /// Seconds between RSS samples.
        #[arg(long, default_value_t = 5.0)]
        every: f64,
        /// 3 s per run, sampled every 0.25 s: checks that the benchmark runs (CI).
        #[arg(long)]
        quick: bool,
        #[arg(short, long, default_value = "bench-memory.json")]
        output: PathBuf,
    },
    /// Simulator frames/s at 128², 256², 640×480 and lock-step environment steps/s (sim,
    /// bridge, loop, policy, reward; no PPO) for each per-step reward.
    Sim {
        /// Frames per size.
        #[arg(long, default_value_t = 200)]
        frames: usize,
        /// Environment steps per reward.
        #[arg(long, default_value_t = 256)]
        steps: u32,
        /// A few frames and steps: checks that the benchmark runs (CI).
        #[arg(long)]
        quick: bool,
        #[arg(short, long, default_value = "bench-sim.json")]
        output: PathBuf,
    },
    /// The other end of `bench transport` (started by it).
    #[command(hide = true)]
    TransportPeer {
        #[arg(long, value_enum)]
        kind: vantage_runtime::bench::transport::Transport,
        #[arg(long)]
        name: String,
        #[arg(long)]
        bytes: usize,
        #[arg(long)]
        iterations: usize,
        #[arg(long)]
        touched: bool,
    },
}

#[derive(clap::Args)]
struct RunArgs {
    /// TOML file with any of the settings `--print-config` shows; every key is documented
    /// in runtime/config/vantage.toml.
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Override one setting: `section.key=value`, e.g. `--set policy.kind=frontier`,
    /// `--set reward.keyframe.min_inliers=20`, `--set source.on_missing=wait`. Repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Loop rate, Hz (rate_hz).
    #[arg(long)]
    rate_hz: Option<f64>,
    /// Run this long, seconds; 0 = until Ctrl-C (seconds).
    #[arg(long)]
    seconds: Option<f64>,
    /// Service prefix shared with the camera source (prefix).
    #[arg(long)]
    prefix: Option<String>,
    /// random | scripted | frontier (policy.kind).
    #[arg(long)]
    policy: Option<String>,
    /// Seed of the random policy (policy.seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Write summary.json and latency.txt here at the end.
    #[arg(long, short)]
    output: Option<PathBuf>,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    print_config: bool,
}

impl RunArgs {
    /// Named flags become `--set` overrides, applied after the file and the `--set`s.
    fn overrides(&self) -> Vec<String> {
        let mut o = self.sets.clone();
        if let Some(v) = self.rate_hz {
            o.push(format!("rate_hz={v:?}"));
        }
        if let Some(v) = self.seconds {
            o.push(format!("seconds={v:?}"));
        }
        if let Some(v) = &self.prefix {
            o.push(format!("prefix={}", toml::Value::String(v.clone())));
        }
        if let Some(v) = &self.policy {
            o.push(format!("policy.kind={}", toml::Value::String(v.clone())));
        }
        if let Some(v) = self.seed {
            o.push(format!("policy.seed={v}"));
        }
        o
    }
}

fn parse_pose(s: &str) -> Result<vantage_sim_bridge::wire::Pose> {
    let v: Vec<f32> = s
        .split(',')
        .map(|x| x.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("pose {s:?}: expected four numbers \"x,y,z,yaw_deg\""))?;
    if v.len() != 4 || v.iter().any(|x| !x.is_finite()) {
        bail!("pose {s:?}: expected four finite numbers \"x,y,z,yaw_deg\"");
    }
    Ok(camera_pose(
        glam::Vec3::new(v[0], v[1], v[2]),
        v[3].to_radians(),
    ))
}

/// Small blocks recycled per thread: the loop's steady state never reaches the system
/// allocator (see `vantage_runtime::alloc`).
#[global_allocator]
static ALLOCATOR: vantage_runtime::alloc::PoolAllocator =
    vantage_runtime::alloc::PoolAllocator::system();

fn run(args: RunArgs) -> Result<()> {
    let system = vantage_runtime::layered::system_config()?;
    let config = vantage_runtime::layered::load(
        system.as_deref(),
        args.config.as_deref(),
        &args.overrides(),
    )?
    .config;
    if args.print_config {
        print!("{}", config.to_toml());
        return Ok(());
    }
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
        .context("installing the SIGINT/SIGTERM handler")?;
    tracing::info!(
        "loop at {} Hz on {:?}, policy {:?}, reward {:?}",
        config.rate_hz,
        config.names().frames,
        config.policy.kind,
        config.reward.kind
    );
    let summary = vantage_runtime::run::run_real_time::<iceoryx2::prelude::ipc::Service>(
        &config,
        Some(Box::new(vantage_runtime::mapper::PoseLog::default())),
        &stop,
        std::io::IsTerminal::is_terminal(&std::io::stderr()),
        |_, _| {},
    )?;
    let text = summary.text();
    println!("{text}");
    if let Some(dir) = &args.output {
        let json = serde_json::to_string_pretty(&summary.json(&config))?;
        write_atomic(&dir.join("summary.json"), json.as_bytes())?;
        write_atomic(&dir.join("latency.txt"), text.as_bytes())?;
        println!("report written to {}", dir.display());
    }
    Ok(())
}

/// Errors are printed with their causes, without a backtrace: they name what was wrong and
/// what to do (set RUST_LOG=debug for more).
fn main() -> std::process::ExitCode {
    match real_main() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn real_main() -> Result<()> {
    // human-readable on a terminal; JSON lines under systemd (journald sets JOURNAL_STREAM)
    // or with VANTAGE_LOG_FORMAT=json. Per-tick telemetry goes over iceoryx2, not here.
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    let json = match std::env::var("VANTAGE_LOG_FORMAT").as_deref() {
        Ok("json") => true,
        Ok(_) => false,
        Err(_) => {
            std::env::var_os("JOURNAL_STREAM").is_some()
                && !std::io::IsTerminal::is_terminal(&std::io::stderr())
        }
    };
    let logs = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    if json {
        logs.json().init();
    } else {
        logs.init();
    }
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    match cli.command {
        Command::Sim {
            scene,
            mode,
            prefix,
            width,
            height,
            seed,
            camera_hz,
            linear_mps,
            angular_dps,
            no_depth,
            supersample,
        } => {
            let source: SceneSource = scene.parse()?;
            let config = SimConfig {
                width,
                height,
                supersample,
                ..SimConfig::default()
            };
            let sim = Simulator::new(&source, config, seed)
                .with_context(|| format!("starting the simulator on {source}"))?;
            tracing::info!(
                "simulator: {source} on {}, free space {:.1} m²",
                sim.adapter(),
                sim.free.free_area_m2()
            );
            let mode = match mode {
                SimMode::LockStep => Mode::LockStep,
                SimMode::RealTime => Mode::RealTime {
                    camera_hz,
                    linear_mps,
                    angular_dps,
                },
            };
            let names = ServiceNames::with_prefix(&prefix);
            tracing::info!(
                "publishing frames on {:?}, taking actions on {:?}",
                names.frames,
                names.actions
            );
            let mut server = BridgeServer::<iceoryx2::prelude::ipc::Service>::new(
                sim,
                BridgeConfig {
                    names,
                    mode,
                    with_depth: !no_depth,
                },
            )?;
            let stop = Arc::new(AtomicBool::new(false));
            let s = stop.clone();
            ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
                .context("installing the SIGINT/SIGTERM handler")?;
            server.serve(&stop)?;
            tracing::info!("stopped: {:?}", server.stats);
        }
        Command::Render {
            scene,
            pose,
            seed,
            width,
            height,
            output,
        } => {
            let source: SceneSource = scene.parse()?;
            let sim = Simulator::new(
                &source,
                SimConfig {
                    width,
                    height,
                    ..SimConfig::default()
                },
                seed,
            )?;
            let pose = match pose {
                Some(p) => parse_pose(&p)?,
                None => sim.pose(),
            };
            let obs = sim.render_at(&pose)?;
            vantage_runtime::report::write_png_rgb(&output, &obs.rgb, width, height)?;
            println!(
                "{}: {source} at {:?} ({})",
                output.display(),
                pose.translation_m,
                sim.adapter()
            );
        }
        Command::Demo(args) => vantage_runtime::demo::run(args)?,
        Command::Run(args) => run(args)?,
        Command::Train(args) => vantage_runtime::train::cli::run(args)?,
        Command::Eval(args) => vantage_runtime::eval::cli::eval(args)?,
        Command::Export(args) => vantage_runtime::eval::cli::export(args)?,
        Command::Doctor(args) => {
            let loaded = args.load();
            let checks = vantage_runtime::doctor::run(
                loaded
                    .as_ref()
                    .map(|l| &l.config)
                    .map_err(|e| format!("{e:#}")),
            );
            print!("{}", vantage_runtime::doctor::table(&checks));
            if checks
                .iter()
                .any(|c| c.status == vantage_runtime::doctor::Status::Fail)
            {
                bail!("a check failed: fix it before `vantage run`");
            }
            println!("ready to run");
        }
        Command::Config {
            which: ConfigWhich::Show(args),
        } => print!("{}", args.load()?.show()),
        Command::Experiment(args) => vantage_runtime::eval::cli::experiment(args)?,
        Command::Curves { runs, output } => {
            vantage_runtime::train::log::compare_runs(&output, &runs)?;
            println!("written to {}", output.display());
        }
        Command::Bench {
            which:
                BenchWhich::Sift {
                    repetitions,
                    quick,
                    output,
                },
        } => {
            let b = vantage_runtime::bench::sift::run(if quick { 3 } else { repetitions })?;
            print!("{}", vantage_runtime::bench::sift::table(&b));
            write_atomic(&output, serde_json::to_string_pretty(&b)?.as_bytes())?;
            println!("written to {}", output.display());
        }
        Command::Bench {
            which:
                BenchWhich::Transport {
                    iterations,
                    quick,
                    output,
                },
        } => {
            use vantage_runtime::bench::transport;
            let sizes: &[usize] = if quick {
                &[64, 4 << 20]
            } else {
                &[64, 1 << 10, 16 << 10, 64 << 10, 256 << 10, 1 << 20, 4 << 20]
            };
            let b = transport::run(sizes, if quick { 40 } else { iterations })?;
            print!("{}", transport::table(&b));
            write_atomic(&output, serde_json::to_string_pretty(&b)?.as_bytes())?;
            transport::plot(&output.with_extension("png"), &b)?;
            println!(
                "written to {} and {}",
                output.display(),
                output.with_extension("png").display()
            );
        }
        Command::Bench {
            which:
                BenchWhich::Loop {
                    seconds,
                    quick,
                    output,
                },
        } => {
            use vantage_runtime::bench::loop_rates;
            vantage_runtime::bench::preload_malloc_count()?;
            let b = if quick {
                loop_rates::run(&[(128, 128)], &[10.0], 1.5)?
            } else {
                loop_rates::run(
                    &[(128, 128), (256, 256), (640, 480)],
                    &[10.0, 30.0, 60.0],
                    seconds,
                )?
            };
            print!("{}", loop_rates::table(&b));
            write_atomic(&output, serde_json::to_string_pretty(&b)?.as_bytes())?;
            let png = output.with_file_name(format!(
                "{}-stages.png",
                output.file_stem().unwrap_or_default().to_string_lossy()
            ));
            loop_rates::plot_stages(&png, &b, 10.0)?;
            println!("written to {} and {}", output.display(), png.display());
        }
        Command::Bench {
            which:
                BenchWhich::Memory {
                    minutes,
                    every,
                    quick,
                    output,
                },
        } => {
            use vantage_runtime::bench::memory;
            let b = if quick {
                memory::run((128, 128), 10.0, 3.0, 0.25, &[false, true])?
            } else {
                memory::run((128, 128), 10.0, minutes * 60.0, every, &[false, true])?
            };
            print!("{}", memory::table(&b));
            write_atomic(&output, serde_json::to_string_pretty(&b)?.as_bytes())?;
            let png = output.with_extension("png");
            memory::plot(&png, &b)?;
            println!("written to {} and {}", output.display(), png.display());
        }
        Command::Bench {
            which:
                BenchWhich::Sim {
                    frames,
                    steps,
                    quick,
                    output,
                },
        } => {
            use vantage_runtime::bench::sim;
            let b = if quick {
                sim::run(&[(128, 128)], 5, 6)?
            } else {
                sim::run(&[(128, 128), (256, 256), (640, 480)], frames, steps)?
            };
            print!("{}", sim::table(&b));
            write_atomic(&output, serde_json::to_string_pretty(&b)?.as_bytes())?;
            println!("written to {}", output.display());
        }
        Command::Bench {
            which:
                BenchWhich::TransportPeer {
                    kind,
                    name,
                    bytes,
                    iterations,
                    touched,
                },
        } => vantage_runtime::bench::transport::peer(kind, &name, bytes, iterations, touched)?,
        Command::Bench {
            which:
                BenchWhich::Mapper {
                    iterations,
                    quick,
                    no_gpu,
                    sh_degrees,
                    output,
                },
        } => {
            let sh_degrees = sh_degrees
                .into_iter()
                .map(vantage_recon::sh::ShDegree::new)
                .collect::<Result<Vec<_>, _>>()
                .context("--sh-degrees")?;
            let rows: &[(u32, usize)] = if quick {
                &[(64, 1000)]
            } else {
                &[(128, 10_000), (256, 10_000), (128, 100_000), (256, 100_000)]
            };
            let b = vantage_runtime::bench::mapper::run(
                rows,
                if quick { 1 } else { iterations },
                !no_gpu,
                &sh_degrees,
            )?;
            print!("{}", vantage_runtime::bench::mapper::table(&b));
            write_atomic(&output, serde_json::to_string_pretty(&b)?.as_bytes())?;
            println!("written to {}", output.display());
        }
    }
    Ok(())
}
