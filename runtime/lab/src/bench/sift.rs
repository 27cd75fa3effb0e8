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
    /// Mean detect + match as a share of a 100 ms tick.
    pub share_of_10hz_tick: f64,
    /// OpenCV single-threaded's mean total at this size ÷ this row's.
    pub speedup_vs_opencv_1_thread: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SiftBench {
    pub machine: String,
    pub opencv_version: String,
    pub rows: Vec<SiftRow>,
}

/// `repetitions` timed detect+match pairs per row (after one untimed warm-up).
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
        let runs = [
            (SiftBackend::OpenCv, 1),
            (SiftBackend::OpenCv, default_threads),
            (SiftBackend::Native, 1),
        ];
        let mut baseline = None;
        for (engine, threads) in runs {
            opencv::core::set_num_threads(threads)?;
            let mut sift = SiftEngine::new(SiftConfig {
                working_width: working,
                max_features: 500,
                engine,
                ..SiftConfig::default()
            })?;
            let (mut fa, mut fb) = (Features::default(), Features::default());
            sift.detect(&a.rgb, w, h, &mut fa)?;
            let (mut detect, mut matching, mut total) = (Vec::new(), Vec::new(), Vec::new());
            let mut inliers = 0;
            for _ in 0..repetitions + 1 {
                let t0 = Instant::now();
                sift.detect(&b.rgb, w, h, &mut fb)?;
                let t1 = Instant::now();
                inliers = sift.match_pair(&fa, &fb, &k, w)?.inliers;
                let t2 = Instant::now();
                detect.push((t1 - t0).as_secs_f64() * 1e3);
                matching.push((t2 - t1).as_secs_f64() * 1e3);
                total.push((t2 - t0).as_secs_f64() * 1e3);
            }
            // drop the warm-up
            let (detect, matching, total) = (
                Timing::of(detect[1..].to_vec()),
                Timing::of(matching[1..].to_vec()),
                Timing::of(total[1..].to_vec()),
            );
            let base = *baseline.get_or_insert(total.mean_ms);
            rows.push(SiftRow {
                width: w,
                height: h,
                working_width: working,
                engine,
                threads: if engine == SiftBackend::Native {
                    1
                } else {
                    threads
                },
                keypoints: fb.len(),
                inliers,
                detect,
                matching,
                share_of_10hz_tick: total.mean_ms / 100.0,
                speedup_vs_opencv_1_thread: base / total.mean_ms,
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
            r.detect.mean_ms,
            r.matching.mean_ms,
            r.total.mean_ms,
            r.share_of_10hz_tick * 100.0,
            r.speedup_vs_opencv_1_thread
        );
    }
    s += "vs OpenCV×1: OpenCV single-threaded's mean total at the same size ÷ the row's (same run)\n";
    s
}
