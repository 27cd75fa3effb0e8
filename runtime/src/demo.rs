//! `vantage demo`: the embedded simulator as a child process over `ipc` in real-time mode,
//! the onboard loop at 10 Hz against it, and a report folder.

use crate::config::{PolicyKind, RunConfig};
use crate::mapper::KeyframeSink;
use crate::report::{write_atomic, write_png_rgb};
use crate::run::run_real_time;
use anyhow::{bail, Context, Result};
use iceoryx2::prelude::ipc;
use std::path::PathBuf;
use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use vantage_sim_bridge::sim::{navmesh::FreeSpace, SceneSource};
use vantage_sim_bridge::wire::{FrameView, KeyframeHeader, Pose};

#[derive(clap::Args, Debug, Clone)]
pub struct DemoArgs {
    /// A .glb/.gltf file or procedural:SEED.
    #[arg(long, default_value = "procedural:7")]
    pub scene: String,
    /// How long to run, seconds.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Loop rate, Hz.
    #[arg(long, default_value_t = 10.0)]
    pub rate_hz: f64,
    /// Seed of the start pose.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The policy steering the camera.
    #[arg(long, value_enum, default_value_t = DemoPolicy::Frontier)]
    pub policy: DemoPolicy,
    /// Report folder.
    #[arg(long, short, default_value = "demo-report")]
    pub output: PathBuf,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy)]
pub enum DemoPolicy {
    /// Frontier exploration over an occupancy grid from depth.
    Frontier,
    /// Walk forward, turn away from walls.
    Scripted,
    /// Seeded uniform random primitives.
    Random,
}

/// Keyframes kept for the report, in slots allocated before the loop starts.
const KEYFRAME_SLOTS: usize = 48;

struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        // SIGTERM first so the simulator shuts down cleanly, then reap
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(3);
        while std::time::Instant::now() < deadline {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Keeps the first keyframes' pixels and every keyframe's pose, beside the loop.
struct ReportSink {
    width: u32,
    height: u32,
    images: Vec<Vec<u8>>,
    poses: Vec<Pose>,
}

impl KeyframeSink for ReportSink {
    fn name(&self) -> &'static str {
        "report"
    }
    fn insert(&mut self, header: &KeyframeHeader, frame: &FrameView) {
        self.poses.push(header.frame.world_from_camera);
        if self.images.len() < KEYFRAME_SLOTS
            && (header.frame.width, header.frame.height) == (self.width, self.height)
        {
            self.images.push(frame.rgb.to_vec());
        }
    }
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
}

pub fn run(args: DemoArgs) -> Result<()> {
    if args.rate_hz <= 0.0 || args.seconds <= 0.0 {
        bail!("--rate-hz and --seconds must be positive");
    }
    let source: SceneSource = args.scene.parse()?;
    let prefix = format!("vantage-demo/{}", std::process::id());
    let exe = std::env::current_exe().context("locating the vantage binary")?;
    let (w, h) = (256u32, 256u32);
    let mut config = RunConfig {
        rate_hz: args.rate_hz,
        seconds: args.seconds,
        width: w,
        height: h,
        prefix: prefix.clone(),
        ..RunConfig::default()
    };
    config.policy.kind = match args.policy {
        DemoPolicy::Frontier => PolicyKind::Frontier,
        DemoPolicy::Scripted => PolicyKind::Scripted,
        DemoPolicy::Random => PolicyKind::Random,
    };
    config.policy.seed = args.seed;
    tracing::info!("starting the simulator ({source}) as a child process");
    let _child = ChildGuard(
        Command::new(exe)
            .args([
                "sim",
                "--mode",
                "real-time",
                "--prefix",
                &prefix,
                "--scene",
                &args.scene,
            ])
            .args([
                "--seed",
                &args.seed.to_string(),
                "--camera-hz",
                &args.rate_hz.to_string(),
            ])
            .spawn()
            .context("spawning `vantage sim`")?,
    );
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C handler")?;

    let sink = ReportSink {
        width: w,
        height: h,
        images: Vec::with_capacity(KEYFRAME_SLOTS),
        poses: Vec::new(),
    };
    let mut last_frame = vec![0u8; (w * h * 3) as usize];
    let summary =
        run_real_time::<ipc::Service>(&config, Some(Box::new(sink)), &stop, true, |frame, _| {
            if frame.rgb.len() == last_frame.len() {
                last_frame.copy_from_slice(frame.rgb);
            }
        })
        .context("running the onboard loop against the simulator")?;
    if summary.interrupted {
        tracing::info!("interrupted; writing the report");
    }
    let report = summary
        .sink
        .as_ref()
        .and_then(|s| s.as_any().downcast_ref::<ReportSink>());
    let (images, keyframe_poses) = match report {
        Some(sink) => (sink.images.clone(), sink.poses.clone()),
        None => (Vec::new(), Vec::new()),
    };

    // the report (beside the loop: after it)
    let dir = &args.output;
    std::fs::create_dir_all(dir.join("keyframes"))
        .with_context(|| format!("creating {}", dir.display()))?;
    for (i, kf) in images.iter().enumerate() {
        write_png_rgb(&dir.join(format!("keyframes/{i:03}.png")), kf, w, h)?;
    }
    write_png_rgb(&dir.join("last_frame.png"), &last_frame, w, h)?;
    let scene = source.load()?;
    let free = FreeSpace::build(&scene, 0.1);
    crate::plot::trajectory_png(
        &dir.join("trajectory.png"),
        &free,
        &summary.trajectory,
        &keyframe_poses,
    )?;
    let text = summary.text();
    println!("\n{text}");
    let mut json = summary.json(&config);
    json["scene"] = serde_json::json!(source.to_string());
    json["keyframes_saved"] = serde_json::json!(images.len());
    json["path_points"] = serde_json::json!(summary.trajectory.len());
    write_atomic(
        &dir.join("summary.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    write_atomic(&dir.join("latency.txt"), text.as_bytes())?;
    println!("report written to {}", dir.display());
    Ok(())
}
