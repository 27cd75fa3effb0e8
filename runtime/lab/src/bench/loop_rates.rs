//! The loop in real time against `vantage sim` in another process over `ipc`, at each frame
//! size and loop rate, with and without the 3DGS mapper consuming keyframes beside it: the
//! per-stage latency histograms, camera-timestamp-to-action, and deadline misses.

use anyhow::{Context, Result};
use serde::Serialize;
use std::process::Command;
use std::sync::atomic::AtomicBool;
use vantage_runtime::config::{PolicyKind, RunConfig};
use vantage_runtime::keyframes::splat::SplatMapperSink;
use vantage_runtime::stats::StageSummary;
use vantage_sim_bridge::child::ChildGuard;

/// What the mapper beside the loop did in a row, the warm-up's keyframe included.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MapperWork {
    pub keyframes: u64,
    /// Optimisation steps (it optimises while no keyframe comes).
    pub iterations: u64,
    pub threads: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct LoopRow {
    pub width: u32,
    pub height: u32,
    pub rate_hz: f64,
    pub mapper: bool,
    /// Recorded for Rerun (`--rerun`): the tap, its logging thread and the map's logger.
    pub viewer: bool,
    /// Ticks the viewer's tap dropped (its queue full); `None` without the viewer.
    pub viewer_dropped: Option<u64>,
    pub seconds: f64,
    pub ticks: u64,
    pub frames: u64,
    pub keyframes: u64,
    /// The mapper's work in the row; `None` with the mapper off.
    pub mapper_work: Option<MapperWork>,
    pub deadline_misses: u64,
    pub worst_overrun_ms: f64,
    /// Ticks started by the camera's frame event, and by the period timer.
    pub frame_wakes: u64,
    pub timer_wakes: u64,
    pub actions: u64,
    /// Decisions whose frame found the agent ready (no primitive running, or one ended by
    /// the frame's capture); their latency is the `frame_to_action_ready` stage.
    pub ready_decisions: u64,
    /// C heap allocations (malloc/calloc/realloc/posix_memalign, OpenCV's included) per tick,
    /// all stages; `None` when the counting interposer was not preloaded.
    pub c_allocs_per_tick: Option<f64>,
    /// The same totals by stage: capture, inference, reward, publish.
    pub c_allocs_by_stage: Option<[u64; 4]>,
    pub stages: Vec<StageSummary>,
}

#[derive(Debug, Clone, Serialize)]
pub struct LoopBench {
    pub machine: String,
    pub policy: String,
    /// The `--set` overrides every row ran with, and the SIFT settings they give.
    pub overrides: Vec<String>,
    pub sift_engine: String,
    pub opencv_threads: i32,
    pub rows: Vec<LoopRow>,
}

/// `vantage sim` (procedural:7, real time at `rate` Hz) in another process on `prefix`.
pub(crate) fn spawn_sim(prefix: &str, (w, h): (u32, u32), rate: f64) -> Result<ChildGuard> {
    let exe = std::env::current_exe()?;
    Ok(ChildGuard(
        Command::new(&exe)
            .args(["sim", "--mode", "real-time", "--prefix", prefix])
            .args(["--width", &w.to_string(), "--height", &h.to_string()])
            .args(["--scene", "procedural:7", "--camera-hz", &rate.to_string()])
            .env("RUST_LOG", "warn")
            .spawn()
            .context("spawning `vantage sim`")?,
    ))
}

/// The policy the loop benchmarks run unless told otherwise.
pub const DEFAULT_CHECKPOINT: &str = "policies/goal_sector";

/// What one loop benchmark row runs: frame size, rate, length and whether the mapper runs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RowSetup {
    pub size: (u32, u32),
    pub rate_hz: f64,
    pub seconds: f64,
    pub mapper: bool,
}

impl RowSetup {
    /// `base` with this row's settings on `prefix`, running the learned policy of
    /// `checkpoint` (resolved as `vantage run` does) sampling, as it ships.
    pub(crate) fn config(
        self,
        base: RunConfig,
        prefix: String,
        checkpoint: &std::path::Path,
    ) -> RunConfig {
        let mut config = RunConfig {
            rate_hz: self.rate_hz,
            seconds: self.seconds,
            width: self.size.0,
            height: self.size.1,
            prefix,
            ..base
        };
        config.policy.kind = PolicyKind::Learned;
        let checkpoint = vantage_runtime::agents::learned::resolve_checkpoint(checkpoint);
        config.policy.checkpoint = checkpoint.display().to_string();
        // as packaging/config.toml ships it; a sample costs one uniform draw more than argmax
        config.policy.greedy = false;
        config.mapper.enabled = self.mapper;
        config.source.wait_s = 30.0;
        config
    }

    /// The default settings with the default policy ([`DEFAULT_CHECKPOINT`]).
    pub(crate) fn default_config(self, prefix: String) -> RunConfig {
        let checkpoint = std::path::Path::new(DEFAULT_CHECKPOINT);
        self.config(RunConfig::default(), prefix, checkpoint)
    }
}

/// The 3DGS mapper thread beside the loop (the CPU fast path on the threads `config`'s
/// `mapper.threads` gives, keyframes at 1/4 size).
pub(crate) fn mapper_sink(
    on: bool,
    config: &RunConfig,
) -> Option<Box<dyn vantage_runtime::keyframes::consumer::KeyframeSink>> {
    on.then(|| {
        Box::new(SplatMapperSink::new(
            vantage_recon::mapper::MapperConfig {
                iterations_per_keyframe: 20,
                threads: config.mapper.mapper_threads(),
                ..Default::default()
            },
            4,
        )) as Box<dyn vantage_runtime::keyframes::consumer::KeyframeSink>
    })
}

/// Every size × rate, mapper off and on, with the learned policy of `checkpoint`; with
/// `viewer`, each mapper setting once more recording for Rerun into `viewer` (one file per
/// row, the row's size, rate and mapper in its name). `overrides` (`section.key=value`, as
/// `vantage run --set`) set any other key of the loop's configuration, e.g.
/// `reward.sift.engine=native` or `opencv_threads=0`.
pub fn run(
    sizes: &[(u32, u32)],
    rates: &[f64],
    seconds: f64,
    checkpoint: &std::path::Path,
    viewer: Option<&std::path::Path>,
    overrides: &[String],
) -> Result<LoopBench> {
    let base = RunConfig::load(None, None, overrides)
        .context("bench loop --set")?
        .config;
    let mut rows = Vec::new();
    let mut policy = String::new();
    for &(w, h) in sizes {
        for &rate in rates {
            let viewers: &[bool] = if viewer.is_some() {
                &[false, true]
            } else {
                &[false]
            };
            for (mapper, &with_viewer) in [false, true]
                .into_iter()
                .flat_map(|m| viewers.iter().map(move |v| (m, v)))
            {
                let prefix = format!(
                    "vantage-bench/loop/{}-{w}x{h}-{rate}-{mapper}-{with_viewer}",
                    std::process::id()
                );
                let _sim = spawn_sim(&prefix, (w, h), rate)?;
                let row = RowSetup {
                    size: (w, h),
                    rate_hz: rate,
                    seconds,
                    mapper,
                };
                let config = row.config(base.clone(), prefix, checkpoint);
                policy.clone_from(&config.policy.checkpoint);
                let record = vantage_record::RecordArgs {
                    rerun: viewer.filter(|_| with_viewer).map(|v| {
                        let stem = v.file_stem().unwrap_or_default().to_string_lossy();
                        let mapper = if mapper { "mapper" } else { "nomapper" };
                        v.with_file_name(format!("{stem}-{w}x{h}-{rate}hz-{mapper}.rrd"))
                    }),
                    rerun_connect: None,
                    rerun_image_every: 1,
                };
                let mut recorder = vantage_record::RunRecorder::start(&record, "bench loop", w, h)?;
                let sink = match (&recorder, mapper_sink(mapper, &config)) {
                    (Some(r), Some(sink)) => Some(r.wrap_sink(sink)),
                    (_, sink) => sink,
                };
                let mut s = vantage_runtime::run::run_real_time::<iceoryx2::prelude::ipc::Service>(
                    &config,
                    sink,
                    &AtomicBool::new(false),
                    false,
                    recorder.as_mut().and_then(|r| r.tap()),
                    |_, _| {},
                )
                .with_context(|| format!("the loop at {w}×{h}, {rate} Hz"))?;
                let work = s
                    .sink
                    .as_mut()
                    .and_then(|k| k.mapper())
                    .map(|(m, _)| MapperWork {
                        keyframes: m.stats.keyframes,
                        iterations: m.stats.iterations,
                        threads: m.config.threads.get(),
                    });
                let viewer_dropped = recorder.map(|r| {
                    let map = s.sink.as_mut().and_then(|k| k.mapper());
                    r.finish(s.counters.ticks, &s.trajectory, map).dropped
                });
                let c_allocs_per_tick = s
                    .counters
                    .c_allocs
                    .map(|a| a.iter().sum::<u64>() as f64 / s.counters.ticks.max(1) as f64);
                rows.push(LoopRow {
                    width: w,
                    height: h,
                    rate_hz: rate,
                    mapper,
                    viewer: with_viewer,
                    viewer_dropped,
                    seconds,
                    ticks: s.counters.ticks,
                    frames: s.counters.frames,
                    keyframes: s.counters.keyframes,
                    mapper_work: work,
                    deadline_misses: s.counters.deadline_misses,
                    worst_overrun_ms: s.counters.worst_overrun_ns as f64 / 1e6,
                    frame_wakes: s.counters.frame_wakes,
                    timer_wakes: s.counters.timer_wakes,
                    actions: s.counters.actions,
                    ready_decisions: s.counters.ready_decisions,
                    c_allocs_per_tick,
                    c_allocs_by_stage: s.counters.c_allocs,
                    stages: s.stages,
                });
            }
        }
    }
    Ok(LoopBench {
        machine: super::machine(),
        policy,
        overrides: overrides.to_vec(),
        sift_engine: base.reward.sift.engine.to_string(),
        opencv_threads: base.opencv_threads,
        rows,
    })
}

fn percent(part: u64, whole: u64) -> String {
    if whole == 0 {
        "-".into()
    } else {
        format!("{:.0} %", 100.0 * part as f64 / whole as f64)
    }
}

fn stage<'a>(r: &'a LoopRow, name: &str) -> Option<&'a StageSummary> {
    r.stages.iter().find(|s| s.stage == name)
}

pub fn table(b: &LoopBench) -> String {
    let mut s = format!(
        "machine: {}; policy {}; SIFT {}, opencv_threads {}{}\n{:<9} {:>4} {:>6} {:>9} {:>7} {:>6} {:>7} {:>10} {:>9} {:>9} {:>9} {:>10} {:>10} {:>7} {:>10} {:>7} {:>12} {:>11}\n",
        b.machine, b.policy, b.sift_engine, b.opencv_threads,
        if b.overrides.is_empty() { String::new() } else { format!(" (--set {})", b.overrides.join(" --set ")) },
        "size", "Hz", "mapper", "map iters", "viewer", "ticks", "misses", "overrun ms", "tick p50", "tick p99", "tick max",
        "reward p99", "infer p99", "locked", "f→a p99 ms", "ready", "ready p99 ms", "C allocs/t"
    );
    for r in &b.rows {
        let us = |name: &str, f: fn(&StageSummary) -> f64| stage(r, name).map_or(f64::NAN, f);
        s.push_str(&format!(
            "{:<9} {:>4} {:>6} {:>9} {:>7} {:>6} {:>7} {:>10.2} {:>9.0} {:>9.0} {:>9.0} {:>10.0} {:>10.0} {:>7} {:>10.1} {:>7} {:>12.2} {:>11}\n",
            format!("{}x{}", r.width, r.height),
            r.rate_hz,
            r.mapper_work
                .map_or("off".to_string(), |w| format!("on/{}", w.threads)),
            r.mapper_work
                .map_or("-".to_string(), |w| w.iterations.to_string()),
            match r.viewer_dropped {
                Some(d) => format!("drop {d}"),
                None => "off".into(),
            },
            r.ticks,
            r.deadline_misses,
            r.worst_overrun_ms,
            us("tick", |s| s.p50_us),
            us("tick", |s| s.p99_us),
            us("tick", |s| s.max_us),
            us("reward", |s| s.p99_us),
            us("inference", |s| s.p99_us),
            percent(r.frame_wakes, r.ticks),
            us("frame_to_action", |s| s.p99_us) / 1000.0,
            percent(r.ready_decisions, r.actions),
            us("frame_to_action_ready", |s| s.p99_us) / 1000.0,
            r.c_allocs_per_tick
                .map_or("-".to_string(), |a| format!("{a:.1}")),
        ));
    }
    s.push_str("µs unless marked; mapper on/N = on N threads (`mapper.threads`), map iters = its optimisation steps;\n");
    s.push_str("locked = ticks started by the camera's frame event;\n");
    s.push_str("f→a = camera timestamp to action published, across processes; ready = decisions whose frame found\n");
    s.push_str(
        "the agent ready (no primitive running, or one ended by its capture), and their f→a p99;\n",
    );
    s.push_str("C allocs/t = C heap allocations per tick (OpenCV's included), with the interposer preloaded\n");
    s
}

/// Per-stage latency histograms, one panel per row at `rate_hz`: x = the (log-2) bucket's
/// upper bound in µs on a log axis, y = share of the stage's samples in that bucket.
pub fn plot_stages(path: &std::path::Path, b: &LoopBench, rate_hz: f64) -> Result<()> {
    let panels: Vec<crate::chart::Panel> = b
        .rows
        .iter()
        .filter(|r| r.rate_hz == rate_hz)
        .map(|r| crate::chart::Panel {
            title: format!(
                "{}×{} at {} Hz, mapper {}",
                r.width,
                r.height,
                r.rate_hz,
                if r.mapper { "on" } else { "off" }
            ),
            x: crate::chart::Axis::log("stage latency, bucket upper bound (µs)"),
            y: crate::chart::Axis::linear("share of the stage's samples"),
            lines: ["inference", "reward", "publish", "tick"]
                .iter()
                .filter_map(|name| {
                    let st = stage(r, name)?;
                    let n = st.count.max(1) as f64;
                    let pts = st
                        .histogram
                        .iter()
                        .map(|[us, c]| (us.max(1.0), c / n))
                        .collect();
                    Some((name.to_string(), pts))
                })
                .collect(),
        })
        .collect();
    crate::chart::multi_png(path, &panels, 2)
}
