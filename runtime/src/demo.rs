//! `vantage demo`: the embedded simulator as a child process over `ipc` in real-time mode,
//! the onboard loop at 10 Hz against it, and a report folder.

use crate::clock::{Clock, FixedRate, RealClock};
use crate::onboard::OnboardLoop;
use crate::policy::ScriptedPolicy;
use crate::report::{write_atomic, write_png_rgb};
use crate::reward::keyframe::SiftKeyframeScorer;
use crate::reward::sift::SiftConfig;
use crate::stats::table;
use anyhow::{bail, Context, Result};
use iceoryx2::prelude::ipc;
use std::path::PathBuf;
use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use vantage_sim_bridge::sim::{navmesh::FreeSpace, SceneSource};
use vantage_sim_bridge::wire::ServiceNames;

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
    /// Report folder.
    #[arg(long, short, default_value = "demo-report")]
    pub output: PathBuf,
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

pub fn run(args: DemoArgs) -> Result<()> {
    if args.rate_hz <= 0.0 || args.seconds <= 0.0 {
        bail!("--rate-hz and --seconds must be positive");
    }
    let source: SceneSource = args.scene.parse()?;
    let prefix = format!("vantage-demo/{}", std::process::id());
    let names = ServiceNames::with_prefix(&prefix);
    let exe = std::env::current_exe().context("locating the vantage binary")?;
    let (w, h) = (256u32, 256u32);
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
    let scorer = SiftKeyframeScorer::new(SiftConfig::default())?;
    let mut lp = OnboardLoop::<ipc::Service>::new(
        &names,
        Box::new(ScriptedPolicy::new()),
        Box::new(scorer),
    )?;

    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C handler")?;

    // wait for the first frame (the child renders its first view after loading the scene)
    let mut clock = RealClock::new();
    let wait_until = clock.now_ns() + 60_000_000_000;
    while lp.counters.frames == 0 {
        if stop.load(Ordering::Relaxed) || clock.now_ns() > wait_until {
            bail!(
                "no frame on {:?} within 60 s: did `vantage sim` start? (see its log above)",
                names.frames
            );
        }
        lp.tick(&clock, |_, _| {})?;
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // reset the counters of the warm-up
    lp.counters = Default::default();
    lp.histograms = crate::stats::StageHistograms::new();

    let ticks = (args.seconds * args.rate_hz).ceil() as u64;
    let mut keyframes: Vec<Vec<u8>> = (0..KEYFRAME_SLOTS)
        .map(|_| vec![0u8; (w * h * 3) as usize])
        .collect();
    let mut keyframe_poses = Vec::with_capacity(KEYFRAME_SLOTS);
    let mut trajectory = Vec::with_capacity(ticks as usize + 1);
    let mut last_frame = vec![0u8; (w * h * 3) as usize];
    let mut kept = 0usize;
    let bar = indicatif::ProgressBar::new(ticks);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} ticks  {msg}")
            .expect("static template"),
    );
    let mut rate = FixedRate::new((1e9 / args.rate_hz) as u64, clock.now_ns());
    for _ in 0..ticks {
        if stop.load(Ordering::Relaxed) {
            tracing::info!("interrupted; writing the report");
            break;
        }
        rate.wait(&mut clock);
        let out = lp.tick(&clock, |frame, score| {
            if frame.rgb.len() == last_frame.len() {
                last_frame.copy_from_slice(frame.rgb);
                if score.keyframe && kept < KEYFRAME_SLOTS {
                    keyframes[kept].copy_from_slice(frame.rgb);
                    keyframe_poses.push(frame.header.world_from_camera);
                    kept += 1;
                }
            }
        })?;
        if let Some(p) = out.pose {
            trajectory.push(p);
        }
        bar.inc(1);
        bar.set_message(format!(
            "keyframes {}  misses {}",
            lp.counters.keyframes, rate.misses
        ));
    }
    bar.finish();
    lp.publish_stop(&clock)?;

    // the report (beside the loop: after it)
    let dir = &args.output;
    std::fs::create_dir_all(dir.join("keyframes"))
        .with_context(|| format!("creating {}", dir.display()))?;
    for (i, kf) in keyframes.iter().take(kept).enumerate() {
        write_png_rgb(&dir.join(format!("keyframes/{i:03}.png")), kf, w, h)?;
    }
    write_png_rgb(&dir.join("last_frame.png"), &last_frame, w, h)?;
    let scene = source.load()?;
    let free = FreeSpace::build(&scene, 0.1);
    crate::plot::trajectory_png(
        &dir.join("trajectory.png"),
        &free,
        &trajectory,
        &keyframe_poses,
    )?;
    let summary = lp.histograms.summary();
    let latency = table(&summary);
    println!("\n{latency}");
    println!(
        "ticks {}  frames {}  stale {}  rejected {}  actions {}  keyframes {}  collisions {}  deadline misses {} (worst overrun {:.1} ms)",
        lp.counters.ticks,
        lp.counters.frames,
        lp.counters.stale_ticks,
        lp.counters.rejected_frames,
        lp.counters.actions,
        lp.counters.keyframes,
        lp.counters.collisions,
        rate.misses,
        rate.worst_overrun_ns as f64 / 1e6
    );
    let json = serde_json::json!({
        "scene": source.to_string(),
        "rate_hz": args.rate_hz,
        "policy": lp.policy.name(),
        "scorer": lp.scorer.name(),
        "counters": lp.counters,
        "deadline_misses": rate.misses,
        "worst_overrun_ms": rate.worst_overrun_ns as f64 / 1e6,
        "stages": summary,
        "keyframes_saved": kept,
        "path_points": trajectory.len(),
    });
    write_atomic(
        &dir.join("summary.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    write_atomic(&dir.join("latency.txt"), latency.as_bytes())?;
    println!("report written to {}", dir.display());
    Ok(())
}
