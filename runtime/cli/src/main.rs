//! `vantage`: the command-line edge. One file per command under `cmd/`; the offline commands
//! (demo, train, eval, export, experiment, curves, bench) come with the default `lab`
//! feature, and the robot's build (the `.deb`) leaves them out.

mod cmd;

use anyhow::Result;
use clap::{Parser, Subcommand};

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

#[derive(Subcommand)]
enum Command {
    /// Run the embedded simulator as a camera source over iceoryx2 (ipc).
    Sim(cmd::sim::SimArgs),
    /// Render one view of a scene to PNG (ground truth at any pose).
    Render(cmd::render::RenderArgs),
    /// The README's main command: the fixed-rate loop against the embedded simulator.
    #[cfg(feature = "lab")]
    Demo(vantage_lab::demo::DemoArgs),
    /// The onboard loop against whatever publishes on the camera service (a robot's camera
    /// driver, or `vantage sim`). Settings: built-in defaults < --config FILE < flags.
    Run(cmd::run::RunArgs),
    /// Train the policy with PPO through the loop, against embedded simulators in
    /// lock-step. Settings: defaults < --config FILE < --set < flags.
    #[cfg(feature = "lab")]
    Train(vantage_lab::train::cli::TrainArgs),
    /// Overlay the learning curves of training runs in one PNG.
    #[cfg(feature = "lab")]
    Curves(cmd::curves::CurvesArgs),
    /// Evaluate an agent (protocol of docs/design.md): explore for --steps, fit the 3DGS map
    /// to the keyframes, score PSNR/SSIM at held-out poses with ground-truth and COLMAP
    /// poses. Writes result.json, renders, the trajectory and map.ply to --out.
    #[cfg(feature = "lab")]
    Eval(vantage_lab::eval::cli::EvalArgs),
    /// Capture as `eval` does and export the keyframes for other reconstruction systems
    /// (COLMAP text model, or nerfstudio/Instant-NGP transforms.json).
    #[cfg(feature = "lab")]
    Export(vantage_lab::eval::cli::ExportArgs),
    /// The evaluation matrix (agents × scenes × seeds × pose conditions), resumable; appends
    /// each run to a JSONL and writes the Markdown report (docs/results.md).
    #[cfg(feature = "lab")]
    Experiment(vantage_lab::eval::cli::ExperimentArgs),
    /// Preflight on the robot: GPU adapter, Vulkan loader, /dev/shm against what the
    /// services preallocate, iceoryx2 stale resources, OpenCV, clock, real-time
    /// permission, the config and the policy checkpoint. Exit status 1 when one fails.
    Doctor(cmd::config::ConfigArgs),
    /// The effective configuration.
    Config {
        #[command(subcommand)]
        which: cmd::config::ConfigWhich,
    },
    /// The Rerun viewer on `.rrd` recordings (`--rerun FILE`), or waiting for a live run
    /// (`--rerun-connect`).
    View(cmd::view::ViewArgs),
    /// Benchmarks: print a table, write JSON.
    #[cfg(feature = "lab")]
    Bench {
        #[command(subcommand)]
        which: cmd::bench::BenchWhich,
    },
}

/// Small blocks recycled per thread: the loop's steady state never reaches the system
/// allocator (see `vantage_runtime::alloc`).
#[global_allocator]
static ALLOCATOR: vantage_runtime::alloc::PoolAllocator =
    vantage_runtime::alloc::PoolAllocator::system();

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
    match Cli::parse().command {
        Command::Sim(args) => cmd::sim::run(args),
        Command::Render(args) => cmd::render::run(args),
        Command::Run(args) => cmd::run::run(args),
        Command::Doctor(args) => cmd::config::doctor(args),
        Command::View(args) => cmd::view::run(args),
        Command::Config {
            which: cmd::config::ConfigWhich::Show(args),
        } => {
            print!("{}", args.load()?.show());
            Ok(())
        }
        #[cfg(feature = "lab")]
        Command::Demo(args) => vantage_lab::demo::run(args),
        #[cfg(feature = "lab")]
        Command::Train(args) => vantage_lab::train::cli::run(args),
        #[cfg(feature = "lab")]
        Command::Curves(args) => cmd::curves::run(args),
        #[cfg(feature = "lab")]
        Command::Eval(args) => vantage_lab::eval::cli::eval(args),
        #[cfg(feature = "lab")]
        Command::Export(args) => vantage_lab::eval::cli::export(args),
        #[cfg(feature = "lab")]
        Command::Experiment(args) => vantage_lab::eval::cli::experiment(args),
        #[cfg(feature = "lab")]
        Command::Bench { which } => cmd::bench::run(which),
    }
}
