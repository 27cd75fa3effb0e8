//! `vantage demo`: the embedded simulator as a child process over `ipc` in real-time mode,
//! the onboard loop at 10 Hz against it, and a report folder.

use anyhow::{bail, Context, Result};
use iceoryx2::prelude::ipc;
use std::path::PathBuf;
use std::process::Command;
use vantage_runtime::agents::learned::resolve_checkpoint;
use vantage_runtime::config::{PolicyKind, RunConfig};
use vantage_runtime::files::{write_atomic, write_png_rgb};
use vantage_runtime::keyframes::consumer::KeyframeSink;
use vantage_runtime::keyframes::splat::SplatMapperSink;
use vantage_runtime::reward::sift::SiftBackend;
use vantage_runtime::run::run_real_time;
use vantage_sim_bridge::child::ChildGuard;
use vantage_sim_bridge::sim::{navmesh::FreeSpace, SceneSource, SimConfig, Simulator};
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
    #[arg(long, value_enum, default_value_t = DemoPolicy::Learned)]
    pub policy: DemoPolicy,
    /// The checkpoint `--policy learned` runs (a run folder or its policy.json).
    #[arg(long, default_value = "policies/goal_sector")]
    pub checkpoint: PathBuf,
    /// A learned policy takes its most likely action; without this it samples (seeded by
    /// --seed), as the default policy was evaluated (docs/agent-unseen.md).
    #[arg(long)]
    pub greedy: bool,
    /// Report folder.
    #[arg(long, short, default_value = "demo-report")]
    pub output: PathBuf,
    /// The camera source: the embedded simulator, or the Python bridge
    /// (sim-bridge/python) serving its stand-in simulator or Habitat-Sim with --scene.
    #[arg(long, value_enum, default_value_t = DemoSource::Sim)]
    pub source: DemoSource,
    /// Whose SIFT scores the keyframes: `native`, our allocation-free engine (the demo's
    /// default: the tick allocates nothing on either heap), or `opencv`, OpenCV's
    /// (`vantage run`'s default, docs/design.md "The SIFT engine").
    #[arg(long, default_value_t = SiftBackend::Native)]
    pub sift_engine: SiftBackend,
    /// The Python for `--source python|habitat` (default: $VANTAGE_PYTHON, else the
    /// repository's .venv, else python3). Habitat needs the conda environment's Python.
    #[arg(long)]
    pub python: Option<PathBuf>,
    #[command(flatten)]
    pub record: vantage_record::RecordArgs,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum DemoSource {
    /// `vantage sim`, the embedded simulator, as a child process.
    Sim,
    /// `python -m vantage_bridge --sim standin` (numpy-rendered round room).
    Python,
    /// `python -m vantage_bridge --sim habitat --scene SCENE` (Habitat-Sim installed).
    Habitat,
}

/// The Python that runs the bridge and the `PYTHONPATH` that finds it, in the repository the
/// assets rule finds (`vantage_sim_bridge::assets`).
fn bridge_python(explicit: Option<&std::path::Path>) -> (PathBuf, PathBuf) {
    use vantage_sim_bridge::assets::resolve;
    let python = explicit
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("VANTAGE_PYTHON").map(PathBuf::from))
        .or_else(|| {
            let venv = resolve(std::path::Path::new(".venv/bin/python"));
            venv.is_absolute().then_some(venv)
        })
        .unwrap_or_else(|| PathBuf::from("python3"));
    (python, resolve(std::path::Path::new("sim-bridge/python")))
}

#[derive(clap::ValueEnum, Debug, Clone, Copy)]
pub enum DemoPolicy {
    /// Frontier exploration over an occupancy grid from depth.
    Frontier,
    /// Walk forward, turn away from walls.
    Scripted,
    /// Seeded uniform random primitives.
    Random,
    /// A trained PPO checkpoint (`--checkpoint`), sampling unless `--greedy`.
    Learned,
}

/// Keyframes kept for the report, in slots allocated before the loop starts.
const KEYFRAME_SLOTS: usize = 48;

#[derive(serde::Serialize)]
struct MapReport {
    gaussians: usize,
    keyframes: u64,
    iterations: u64,
    training_psnr_db: f32,
    held_out: usize,
    held_out_psnr_db: f32,
}

/// Renders the map beside ground truth at (up to 4) keyframe views and 4 held-out poses,
/// writes `map/*.png` (map left, truth right) and returns the PSNRs.
fn map_report(
    dir: &std::path::Path,
    source: &SceneSource,
    seed: u64,
    map: &mut SplatMapperSink,
    w: u32,
    h: u32,
) -> Result<MapReport> {
    use vantage_recon::mapper::rgb_to_u8;
    use vantage_recon::metrics::psnr_u8;
    let f = map.downsample;
    let (mw, mh) = (w / f, h / f);
    let sim = Simulator::new(source, SimConfig::sized(w, h), seed)?;
    let k = sim.config.intrinsics();
    std::fs::create_dir_all(dir.join("map"))?;
    let start = sim.pose().translation();
    let held_out = sim.held_out_poses(
        4,
        seed ^ 0x4d41_5000,
        glam::Vec2::new(start.x, start.z),
        1.0,
    );
    let training: Vec<Pose> = {
        let n = map.cameras.len();
        let step = (n / 4).max(1);
        (0..n)
            .step_by(step)
            .take(4)
            .map(|i| {
                let c = map.cameras[i];
                Pose::from_glam(c.centre, glam::Quat::from_mat3(&c.rotation))
            })
            .collect()
    };
    let mut psnr = |poses: &[Pose], name: &str| -> Result<f32> {
        let mut total = 0.0;
        for (i, pose) in poses.iter().enumerate() {
            let truth = sim.render_at(pose)?;
            let header = vantage_sim_bridge::wire::FrameHeader {
                width: w,
                height: h,
                ..Default::default()
            };
            let view = FrameView {
                header: &header,
                rgb: &truth.rgb,
                depth_mm: None,
            };
            let (truth_small, _) = vantage_runtime::keyframes::splat::downsample(&view, f);
            let camera = vantage_runtime::keyframes::splat::camera_of(pose, &k, w, h, f);
            let rendered = rgb_to_u8(&map.mapper.render(&camera).colour);
            total += psnr_u8(&rendered, &truth_small).min(60.0);
            // side by side, ×2 nearest
            let (sw, sh) = (mw * 4, mh * 2);
            let mut img = vec![0u8; (sw * sh * 3) as usize];
            for y in 0..sh {
                for x in 0..sw {
                    let (src, xx) = if x < mw * 2 {
                        (&rendered, x / 2)
                    } else {
                        (&truth_small, (x - mw * 2) / 2)
                    };
                    let si = ((y / 2) * mw + xx) as usize * 3;
                    let di = (y * sw + x) as usize * 3;
                    img[di..di + 3].copy_from_slice(&src[si..si + 3]);
                }
            }
            write_png_rgb(&dir.join(format!("map/{name}_{i}.png")), &img, sw, sh)?;
        }
        Ok(total / poses.len().max(1) as f32)
    };
    let training_psnr_db = psnr(&training, "keyframe")?;
    let held_out_psnr_db = psnr(&held_out, "held_out")?;
    Ok(MapReport {
        gaussians: map.mapper.gaussians.len(),
        keyframes: map.mapper.stats.keyframes,
        iterations: map.mapper.stats.iterations,
        training_psnr_db,
        held_out: held_out.len(),
        held_out_psnr_db,
    })
}

/// Keeps the first keyframes' pixels and every keyframe's pose, beside the loop.
struct ReportSink {
    width: u32,
    height: u32,
    images: Vec<Vec<u8>>,
    poses: Vec<Pose>,
}

/// The report's keyframe copies and the 3DGS mapper, both fed by the mapper thread.
struct DemoSink {
    report: ReportSink,
    map: SplatMapperSink,
}

impl KeyframeSink for DemoSink {
    fn name(&self) -> &'static str {
        "demo"
    }
    fn insert(&mut self, header: &KeyframeHeader, frame: &FrameView) {
        self.report.insert(header, frame);
        self.map.insert(header, frame);
    }
    fn idle(&mut self) {
        self.map.idle();
    }
    fn mapper(&mut self) -> Option<(&mut vantage_recon::mapper::Mapper, u32)> {
        self.map.mapper()
    }
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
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
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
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
    // before anything starts: a refused flag costs nothing
    let mut recorder = vantage_record::RunRecorder::start(&args.record, "demo", w, h)?;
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
        DemoPolicy::Learned => PolicyKind::Learned,
    };
    config.policy.checkpoint = resolve_checkpoint(&args.checkpoint).display().to_string();
    config.policy.seed = args.seed;
    config.policy.greedy = args.greedy;
    config.reward.sift.engine = args.sift_engine;
    let mut command = match args.source {
        DemoSource::Sim => {
            let mut c = Command::new(exe);
            c.args(["sim", "--mode", "real-time", "--prefix", &prefix])
                .args(["--scene", &args.scene, "--seed", &args.seed.to_string()])
                .args(["--camera-hz", &args.rate_hz.to_string()]);
            c
        }
        DemoSource::Python | DemoSource::Habitat => {
            let (python, path) = bridge_python(args.python.as_deref());
            let mut c = Command::new(&python);
            c.env("PYTHONPATH", path)
                .args(["-m", "vantage_bridge", "--prefix", &prefix])
                .args(["--width", &w.to_string(), "--height", &h.to_string()])
                .args(["--seed", &args.seed.to_string()])
                .args(["--rate-hz", &args.rate_hz.to_string()]);
            if args.source == DemoSource::Habitat {
                c.args(["--sim", "habitat", "--scene", &args.scene]);
            } else {
                c.args(["--sim", "standin"]);
            }
            c
        }
    };
    tracing::info!(
        "starting the camera source ({:?}, {source}) as a child process",
        args.source
    );
    let _child = ChildGuard(
        command
            .spawn()
            .with_context(|| format!("spawning the camera source {command:?}"))?,
    );
    let stop =
        vantage_runtime::console::stop_on_signal().context("installing the Ctrl-C handler")?;

    let sink = DemoSink {
        report: ReportSink {
            width: w,
            height: h,
            images: Vec::with_capacity(KEYFRAME_SLOTS),
            poses: Vec::new(),
        },
        // `vantage run`'s mapper settings: keyframes at half the frame's size (128² of the
        // default 256²), which the CPU footprint path maps in the demo's idle time
        map: config.mapper.splat_sink(),
    };
    let sink: Box<dyn KeyframeSink> = match &recorder {
        Some(r) => r.wrap_sink(Box::new(sink)),
        None => Box::new(sink),
    };
    let mut last_frame = vec![0u8; (w * h * 3) as usize];
    let mut summary = run_real_time::<ipc::Service>(
        &config,
        Some(sink),
        &stop,
        true,
        recorder.as_mut().and_then(|r| r.tap()),
        |frame, _| {
            if frame.rgb.len() == last_frame.len() {
                last_frame.copy_from_slice(frame.rgb);
            }
        },
    )
    .context("running the onboard loop against the simulator")?;
    if summary.interrupted {
        tracing::info!("interrupted; writing the report");
    }
    let mut sink = summary.sink.take();
    let mut demo_sink = sink
        .as_mut()
        .and_then(|s| s.as_any_mut().downcast_mut::<DemoSink>());
    // the recording's end: the whole path and the final map
    let viewer = recorder.map(|r| {
        let map = demo_sink
            .as_mut()
            .map(|d| (&mut d.map.mapper, d.map.downsample));
        r.finish(summary.counters.ticks, &summary.trajectory, map)
    });
    let (images, keyframe_poses) = match &demo_sink {
        Some(sink) => (sink.report.images.clone(), sink.report.poses.clone()),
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
    // the trajectory and the map's scores need the scene in our simulator (the stand-in's
    // round room is not one; a Habitat .glb may load)
    let scene = match args.source {
        DemoSource::Python => None,
        _ => match source.load() {
            Ok(s) => Some(s),
            Err(e) if args.source == DemoSource::Habitat => {
                tracing::warn!(
                    "{source} does not load here ({e}): no trajectory plot or map scores"
                );
                None
            }
            Err(e) => return Err(e.into()),
        },
    };
    // the map itself, for 3DGS viewers and trainers
    if let Some(sink) = &demo_sink {
        write_atomic(
            &dir.join("map.ply"),
            &vantage_recon::ply::write(&sink.map.mapper.gaussians),
        )?;
    }
    let map_report = match (&scene, demo_sink) {
        (Some(scene), sink) => {
            let free = FreeSpace::build(scene, 0.1);
            crate::plot::trajectory_png(
                &dir.join("trajectory.png"),
                &free,
                &summary.trajectory,
                &keyframe_poses,
                &[],
            )?;
            match sink {
                Some(sink) => Some(map_report(dir, &source, args.seed, &mut sink.map, w, h)?),
                None => None,
            }
        }
        (None, _) => None,
    };
    let mut text = summary.text();
    if let Some(m) = &map_report {
        text += &format!(
            "map: {} Gaussians from {} keyframes, {} iterations; PSNR at {}² on keyframe views {:.2} dB, on {} held-out poses {:.2} dB\n",
            m.gaussians, m.keyframes, m.iterations, w / config.mapper.downsample, m.training_psnr_db, m.held_out, m.held_out_psnr_db
        );
    }
    println!("\n{text}");
    let mut json = summary.json(&config);
    json["map"] = serde_json::to_value(&map_report)?;
    json["scene"] = serde_json::json!(source.to_string());
    json["keyframes_saved"] = serde_json::json!(images.len());
    json["path_points"] = serde_json::json!(summary.trajectory.len());
    json["trajectory"] = serde_json::json!(summary
        .trajectory
        .iter()
        .map(|p| p.translation_m)
        .collect::<Vec<_>>());
    json["rerun"] = serde_json::to_value(viewer)?;
    write_atomic(
        &dir.join("summary.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    write_atomic(&dir.join("latency.txt"), text.as_bytes())?;
    println!("report written to {}", dir.display());
    Ok(())
}
