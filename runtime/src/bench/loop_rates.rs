//! The loop in real time against `vantage sim` in another process over `ipc`, at each frame
//! size and loop rate, with and without the 3DGS mapper consuming keyframes beside it: the
//! per-stage latency histograms, camera-timestamp-to-action, and deadline misses.

use crate::config::{PolicyKind, RunConfig};
use crate::demo::ChildGuard;
use crate::mapping::SplatMapperSink;
use crate::stats::StageSummary;
use anyhow::{Context, Result};
use serde::Serialize;
use std::process::Command;
use std::sync::atomic::AtomicBool;

#[derive(Debug, Clone, Serialize)]
pub struct LoopRow {
    pub width: u32,
    pub height: u32,
    pub rate_hz: f64,
    pub mapper: bool,
    pub seconds: f64,
    pub ticks: u64,
    pub frames: u64,
    pub keyframes: u64,
    pub deadline_misses: u64,
    pub worst_overrun_ms: f64,
    pub stages: Vec<StageSummary>,
}

#[derive(Debug, Clone, Serialize)]
pub struct LoopBench {
    pub machine: String,
    pub policy: String,
    pub rows: Vec<LoopRow>,
}

pub fn run(sizes: &[(u32, u32)], rates: &[f64], seconds: f64) -> Result<LoopBench> {
    let exe = std::env::current_exe()?;
    let checkpoint =
        crate::demo::resolve_checkpoint(std::path::Path::new("policies/sift_keyframe_novelty"));
    let mut rows = Vec::new();
    for &(w, h) in sizes {
        for &rate in rates {
            for mapper in [false, true] {
                let prefix = format!(
                    "vantage-bench/loop/{}-{w}x{h}-{rate}-{mapper}",
                    std::process::id()
                );
                let _sim = ChildGuard(
                    Command::new(&exe)
                        .args(["sim", "--mode", "real-time", "--prefix", &prefix])
                        .args(["--width", &w.to_string(), "--height", &h.to_string()])
                        .args(["--scene", "procedural:7", "--camera-hz", &rate.to_string()])
                        .env("RUST_LOG", "warn")
                        .spawn()
                        .context("spawning `vantage sim`")?,
                );
                let mut config = RunConfig {
                    rate_hz: rate,
                    seconds,
                    width: w,
                    height: h,
                    prefix,
                    ..RunConfig::default()
                };
                config.policy.kind = PolicyKind::Learned;
                config.policy.checkpoint = checkpoint.display().to_string();
                config.policy.greedy = true;
                config.mapper.enabled = mapper;
                config.source.wait_s = 30.0;
                let sink: Option<Box<dyn crate::mapper::KeyframeSink>> = mapper.then(|| {
                    Box::new(SplatMapperSink::new(
                        vantage_recon::mapper::MapperConfig {
                            iterations_per_keyframe: 20,
                            ..Default::default()
                        },
                        4,
                    )) as Box<dyn crate::mapper::KeyframeSink>
                });
                let s = crate::run::run_real_time::<iceoryx2::prelude::ipc::Service>(
                    &config,
                    sink,
                    &AtomicBool::new(false),
                    false,
                    |_, _| {},
                )
                .with_context(|| format!("the loop at {w}×{h}, {rate} Hz"))?;
                rows.push(LoopRow {
                    width: w,
                    height: h,
                    rate_hz: rate,
                    mapper,
                    seconds,
                    ticks: s.counters.ticks,
                    frames: s.counters.frames,
                    keyframes: s.counters.keyframes,
                    deadline_misses: s.counters.deadline_misses,
                    worst_overrun_ms: s.counters.worst_overrun_ns as f64 / 1e6,
                    stages: s.stages,
                });
            }
        }
    }
    Ok(LoopBench {
        machine: super::machine(),
        policy: checkpoint.display().to_string(),
        rows,
    })
}

fn stage<'a>(r: &'a LoopRow, name: &str) -> Option<&'a StageSummary> {
    r.stages.iter().find(|s| s.stage == name)
}

pub fn table(b: &LoopBench) -> String {
    let mut s = format!(
        "machine: {}; policy {}\n{:<9} {:>4} {:>6} {:>6} {:>7} {:>10} {:>9} {:>9} {:>9} {:>10} {:>10} {:>10}\n",
        b.machine, b.policy, "size", "Hz", "mapper", "ticks", "misses", "overrun ms", "tick p50", "tick p99", "tick max",
        "reward p99", "infer p99", "f→a p99 ms"
    );
    for r in &b.rows {
        let us = |name: &str, f: fn(&StageSummary) -> f64| stage(r, name).map_or(f64::NAN, f);
        s.push_str(&format!(
            "{:<9} {:>4} {:>6} {:>6} {:>7} {:>10.2} {:>9.0} {:>9.0} {:>9.0} {:>10.0} {:>10.0} {:>10.1}\n",
            format!("{}x{}", r.width, r.height),
            r.rate_hz,
            if r.mapper { "on" } else { "off" },
            r.ticks,
            r.deadline_misses,
            r.worst_overrun_ms,
            us("tick", |s| s.p50_us),
            us("tick", |s| s.p99_us),
            us("tick", |s| s.max_us),
            us("reward", |s| s.p99_us),
            us("inference", |s| s.p99_us),
            us("frame_to_action", |s| s.p99_us) / 1000.0,
        ));
    }
    s.push_str("µs unless marked; f→a = camera timestamp to action published, across processes\n");
    s
}
