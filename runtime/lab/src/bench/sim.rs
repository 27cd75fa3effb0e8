//! Simulator and environment throughput: frames/s the embedded simulator renders (colour +
//! depth, lavapipe here), and lock-step environment steps/s — simulator, bridge, loop, policy
//! and per-step reward, as in training but without the PPO update — for each reward.

use crate::eval::capture::{capture, CaptureSpec};
use anyhow::Result;
use serde::Serialize;
use std::time::Instant;
use vantage_runtime::config::RewardConfig;
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};

#[derive(Debug, Clone, Serialize)]
pub struct RenderRow {
    pub width: u32,
    pub height: u32,
    pub frames: usize,
    pub frames_per_s: f64,
    pub ms_per_frame: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct StepRow {
    /// The reward mix.
    pub reward: String,
    pub width: u32,
    pub height: u32,
    pub steps: u32,
    pub steps_per_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SimBench {
    pub machine: String,
    pub adapter: String,
    pub render: Vec<RenderRow>,
    pub steps: Vec<StepRow>,
}

fn sim(w: u32, h: u32) -> Result<Simulator> {
    Ok(Simulator::new(
        &SceneSource::Procedural(7),
        SimConfig::sized(w, h),
        0,
    )?)
}

pub fn run(sizes: &[(u32, u32)], frames: usize, steps: u32) -> Result<SimBench> {
    let mut render = Vec::new();
    let mut adapter = String::new();
    for &(w, h) in sizes {
        let mut s = sim(w, h)?;
        adapter = s.adapter();
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        let mut depth = vec![0f32; (w * h) as usize];
        s.render_into(&mut rgb, &mut depth)?; // warm-up
        let t0 = Instant::now();
        for i in 0..frames {
            s.step(if i % 4 == 0 {
                vantage_sim_bridge::wire::Primitive::MoveForward
            } else {
                vantage_sim_bridge::wire::Primitive::TurnLeft
            });
            s.render_into(&mut rgb, &mut depth)?;
        }
        let secs = t0.elapsed().as_secs_f64();
        render.push(RenderRow {
            width: w,
            height: h,
            frames,
            frames_per_s: frames as f64 / secs,
            ms_per_frame: secs * 1e3 / frames as f64,
        });
    }
    let mut rows = Vec::new();
    for mix in [
        "novelty",
        "sift_matches",
        "sift_keyframe",
        "sift_keyframe+0.5*novelty",
    ] {
        let reward = RewardConfig {
            mix: mix.into(),
            ..RewardConfig::default()
        };
        let t0 = Instant::now();
        capture(
            sim(128, 128)?,
            Box::new(vantage_runtime::agents::RandomPolicy::new(1)),
            &CaptureSpec {
                steps,
                seed: 0,
                reward: &reward,
                surface: &[],
                limits: vantage_sim_bridge::sim::ViewLimits::ANY,
                hold_out_every: 0,
                map_every: 0,
                trace_every: 0,
            },
            None,
        )?;
        rows.push(StepRow {
            reward: mix.into(),
            width: 128,
            height: 128,
            steps,
            steps_per_s: steps as f64 / t0.elapsed().as_secs_f64(),
        });
    }
    Ok(SimBench {
        machine: super::machine(),
        adapter,
        render,
        steps: rows,
    })
}

pub fn table(b: &SimBench) -> String {
    let mut s = format!("machine: {}; adapter {}\n", b.machine, b.adapter);
    s.push_str(&format!(
        "{:<10} {:>8} {:>10} {:>10}\n",
        "render", "frames", "frames/s", "ms/frame"
    ));
    for r in &b.render {
        s.push_str(&format!(
            "{:<10} {:>8} {:>10.1} {:>10.2}\n",
            format!("{}x{}", r.width, r.height),
            r.frames,
            r.frames_per_s,
            r.ms_per_frame
        ));
    }
    s.push_str(&format!(
        "{:<24} {:>8} {:>10}\n",
        "lock-step env, 128²", "steps", "steps/s"
    ));
    for r in &b.steps {
        s.push_str(&format!(
            "{:<24} {:>8} {:>10.1}\n",
            r.reward.clone(),
            r.steps,
            r.steps_per_s
        ));
    }
    s
}
