//! `vantage sim`: the embedded simulator as a camera source over iceoryx2 (`ipc`).

use anyhow::{Context, Result};
use clap::ValueEnum;
use vantage_sim_bridge::server::{BridgeConfig, BridgeServer, Mode};
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::ServiceNames;

#[derive(Clone, Copy, ValueEnum)]
pub enum SimMode {
    /// One frame per action (training, evaluation).
    LockStep,
    /// Frames at the camera rate while primitives execute at fixed speeds.
    RealTime,
}

/// Run the embedded simulator as a camera source over iceoryx2 (ipc).
#[derive(clap::Args)]
pub struct SimArgs {
    /// A .glb/.gltf file or procedural:SEED.
    #[arg(long, default_value = "procedural:0")]
    pub scene: String,
    #[arg(long, value_enum, default_value_t = SimMode::RealTime)]
    pub mode: SimMode,
    /// Service prefix; the frames go to <prefix>/camera/frames.
    #[arg(long, default_value = "vantage")]
    pub prefix: String,
    #[arg(long, default_value_t = 256)]
    pub width: u32,
    #[arg(long, default_value_t = 256)]
    pub height: u32,
    /// Seed of the start pose.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Camera rate in real-time mode, Hz.
    #[arg(long, default_value_t = 10.0)]
    pub camera_hz: f32,
    /// Forward speed in real-time mode, m/s.
    #[arg(long, default_value_t = 0.5)]
    pub linear_mps: f32,
    /// Turn speed in real-time mode, degrees/s.
    #[arg(long, default_value_t = 45.0)]
    pub angular_dps: f32,
    /// Leave the depth plane out of the frames.
    #[arg(long)]
    pub no_depth: bool,
    /// Render at N× the size and box-filter down (anti-aliased frames, as a camera's;
    /// 1 = point-sampled, what the committed policies were trained on).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=8))]
    pub supersample: u32,
}

pub fn run(args: SimArgs) -> Result<()> {
    let SimArgs {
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
    } = args;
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
    let stop = vantage_runtime::console::stop_on_signal()
        .context("installing the SIGINT/SIGTERM handler")?;
    server.serve(&stop)?;
    tracing::info!("stopped: {:?}", server.stats);
    Ok(())
}
