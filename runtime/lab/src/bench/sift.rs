//! Per-frame cost of SIFT detect + match (ratio test + essential-matrix RANSAC) at 128²,
//! 256², 640×480 and the loop's default (256² frames at a 128 working width), by both
//! engines in one run: OpenCV single-threaded and at its default thread count, and the
//! native engine (single-threaded). Each row's speed-up is against OpenCV single-threaded at
//! the same size. Frames are simulator renders 10° apart.

use super::{machine, Timing};
use anyhow::{Context, Result};
use serde::Serialize;
use std::time::Instant;
use vantage_runtime::reward::sift::{Features, SiftBackend, SiftConfig, SiftEngine};
use vantage_sim_bridge::sim::agent::camera_pose;
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};

#[derive(Debug, Clone, Serialize)]
pub struct SiftRow {
    pub width: u32,
    pub height: u32,
    /// SIFT's working width (0 = the frame's).
    pub working_width: u32,
    pub engine: SiftBackend,
    /// OpenCV's thread count (the native engine runs on the caller's thread: 1).
    pub threads: i32,
    pub keypoints: usize,
    pub inliers: usize,
    pub detect: Timing,
    pub matching: Timing,
    pub total: Timing,
    /// Median detect + match as a share of a 100 ms tick.
    pub share_of_10hz_tick: f64,
    /// OpenCV single-threaded's median total at this size ÷ this row's (medians: a shared
    /// VM's slow spells move means by tens of percent).
    pub speedup_vs_opencv_1_thread: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SiftBench {
    pub machine: String,
    pub opencv_version: String,
    pub rows: Vec<SiftRow>,
}

/// One engine's timings at one size.
struct Run {
    engine: SiftBackend,
    threads: i32,
    sift: SiftEngine,
    first: Features,
    second: Features,
    detect: Vec<f64>,
    matching: Vec<f64>,
    total: Vec<f64>,
    inliers: usize,
}

/// `repetitions` timed detect+match pairs per row (after one untimed warm-up), the engines
/// taking turns repetition by repetition so that a slow spell of a shared machine falls on
/// all of them alike.
pub fn run(repetitions: usize) -> Result<SiftBench> {
    let default_threads = opencv::core::get_num_threads()?;
    let mut rows: Vec<SiftRow> = Vec::new();
    // (frame size, working width): full-size SIFT at each size, and the loop's default
    for (w, h, working) in [(128, 128, 0), (256, 256, 0), (640, 480, 0), (256, 256, 128)] {
        let sim = Simulator::new(&SceneSource::Procedural(7), SimConfig::sized(w, h), 1)
            .context("starting the simulator for the SIFT benchmark")?;
        let k = sim.config.intrinsics();
        let a = sim.observe()?;
        let yaw = sim.agent.yaw_rad + 10f32.to_radians();
        let b = sim.render_at(&camera_pose(a.world_from_camera.translation(), yaw))?;
        let mut runs = Vec::new();
        for (engine, threads) in [
            (SiftBackend::OpenCv, 1),
            (SiftBackend::OpenCv, default_threads),
            (SiftBackend::Native, 1),
        ] {
            opencv::core::set_num_threads(threads)?;
            let mut sift = SiftEngine::new(SiftConfig {
                working_width: working,
                max_features: 500,
                engine,
                ..SiftConfig::default()
            })?;
            let mut first = Features::default();
            sift.detect(&a.rgb, w, h, &mut first)?;
            runs.push(Run {
                engine,
                threads,
                sift,
                first,
                second: Features::default(),
                detect: Vec::new(),
                matching: Vec::new(),
                total: Vec::new(),
                inliers: 0,
            });
        }
        // the first repetition warms up and is dropped
        for rep in 0..repetitions + 1 {
            for run in runs.iter_mut() {
                opencv::core::set_num_threads(run.threads)?;
                let t0 = Instant::now();
                run.sift.detect(&b.rgb, w, h, &mut run.second)?;
                let t1 = Instant::now();
                run.inliers = run.sift.match_pair(&run.first, &run.second, &k, w)?.inliers;
                let t2 = Instant::now();
                if rep > 0 {
                    run.detect.push((t1 - t0).as_secs_f64() * 1e3);
                    run.matching.push((t2 - t1).as_secs_f64() * 1e3);
                    run.total.push((t2 - t0).as_secs_f64() * 1e3);
                }
            }
        }
        let mut baseline = None;
        for run in runs {
            let total = Timing::of(run.total);
            let base = *baseline.get_or_insert(total.p50_ms);
            rows.push(SiftRow {
                width: w,
                height: h,
                working_width: working,
                engine: run.engine,
                threads: if run.engine == SiftBackend::Native {
                    1
                } else {
                    run.threads
                },
                keypoints: run.second.len(),
                inliers: run.inliers,
                detect: Timing::of(run.detect),
                matching: Timing::of(run.matching),
                share_of_10hz_tick: total.p50_ms / 100.0,
                speedup_vs_opencv_1_thread: base / total.p50_ms,
                total,
            });
        }
    }
    opencv::core::set_num_threads(default_threads)?;
    Ok(SiftBench {
        machine: machine(),
        opencv_version: opencv::core::get_version_string()?,
        rows,
    })
}

pub fn table(b: &SiftBench) -> String {
    let mut s = format!(
        "SIFT detect + match, {} (OpenCV {})\n",
        b.machine, b.opencv_version
    );
    s += &format!(
        "{:<10} {:>8} {:>7} {:>8} {:>6} {:>8} {:>11} {:>11} {:>11} {:>10} {:>11}\n",
        "frame",
        "working",
        "engine",
        "threads",
        "kp",
        "inliers",
        "detect ms",
        "match ms",
        "total ms",
        "10 Hz tick",
        "vs OpenCV×1"
    );
    for r in &b.rows {
        let working = if r.working_width == 0 {
            r.width
        } else {
            r.working_width
        };
        s += &format!(
            "{:<10} {:>8} {:>7} {:>8} {:>6} {:>8} {:>11.2} {:>11.2} {:>11.2} {:>9.1}% {:>10.2}×\n",
            format!("{}x{}", r.width, r.height),
            working,
            r.engine.to_string(),
            r.threads,
            r.keypoints,
            r.inliers,
            r.detect.p50_ms,
            r.matching.p50_ms,
            r.total.p50_ms,
            r.share_of_10hz_tick * 100.0,
            r.speedup_vs_opencv_1_thread
        );
    }
    s += "medians; the engines take turns each repetition; vs OpenCV×1: OpenCV \
        single-threaded's median total at the same size ÷ the row's (same run)\n";
    s
}
