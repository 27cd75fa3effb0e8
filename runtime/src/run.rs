//! The real-time driver shared by `vantage run` and `vantage demo`: waits for the camera
//! source, starts the mapper consumer beside the loop, paces ticks with absolute deadlines,
//! and returns what a report needs. Everything unbounded happens before or after the loop.

use crate::clock::{Clock, FixedRate, RealClock};
use crate::config::{OnMissingSource, RunConfig};
use crate::keyframes::consumer::{ConsumerStats, KeyframeSink, MapperThread};
use crate::onboard::{LoopCounters, LoopError, OnboardLoop, TickOutcome};
use crate::reward::Score;
use crate::stats::StageSummary;
use crate::tap::Tap;
use iceoryx2::service::Service;
use std::sync::atomic::{AtomicBool, Ordering};
use vantage_sim_bridge::wire::{FrameView, Pose};

/// Poses kept for the trajectory plot (a long run keeps the first ones and counts the rest).
const TRAJECTORY_CAPACITY: usize = 100_000;

pub struct RunSummary {
    pub counters: LoopCounters,
    pub stages: Vec<StageSummary>,
    pub mapper: Option<ConsumerStats>,
    pub sink: Option<Box<dyn KeyframeSink>>,
    pub trajectory: Vec<Pose>,
    pub policy: &'static str,
    pub scorer: &'static str,
    pub interrupted: bool,
}

impl RunSummary {
    pub fn json(&self, config: &RunConfig) -> serde_json::Value {
        serde_json::json!({
            "rate_hz": config.rate_hz,
            "policy": self.policy,
            "scorer": self.scorer,
            "counters": self.counters,
            "deadline_misses": self.counters.deadline_misses,
            "worst_overrun_ms": self.counters.worst_overrun_ns as f64 / 1e6,
            "stages": self.stages,
            "mapper": self.mapper,
            "interrupted": self.interrupted,
            "config": config,
        })
    }

    /// The lines printed at the end of a run.
    pub fn text(&self) -> String {
        let c = &self.counters;
        let mut s = crate::stats::table(&self.stages);
        s += &format!(
            "ticks {}  frames {}  stale {}  rejected {}  source losses {}  actions {}  keyframes {}  collisions {}\n",
            c.ticks, c.frames, c.stale_ticks, c.rejected_frames, c.source_losses, c.actions, c.keyframes, c.collisions
        );
        s += &format!(
            "deadline misses {} (worst overrun {:.2} ms)\n",
            c.deadline_misses,
            c.worst_overrun_ns as f64 / 1e6
        );
        if let Some(m) = &self.mapper {
            s += &format!(
                "mapper: received {} keyframes, dropped {} (slow consumer), rejected {}\n",
                m.received, m.dropped, m.rejected
            );
        }
        match c.c_allocs {
            Some([capture, inference, reward, publish]) => {
                let t = c.ticks.max(1) as f64;
                s += &format!(
                    "C heap allocations per tick (malloc interposer): capture {:.2}  inference {:.2}  reward {:.2}  publish {:.2}\n",
                    capture as f64 / t,
                    inference as f64 / t,
                    reward as f64 / t,
                    publish as f64 / t
                );
            }
            None => {
                s += "C heap allocations: not counted (preload libvantage_malloc_count.so to count them)\n"
            }
        }
        s
    }
}

/// Runs the loop in real time against whatever publishes on the configured camera service.
/// `on_frame` sees each accepted frame (keep it bounded); `tap`, when given, copies each
/// tick's record out for a viewer beside the loop.
pub fn run_real_time<S: Service + 'static>(
    config: &RunConfig,
    sink: Option<Box<dyn KeyframeSink>>,
    stop: &AtomicBool,
    progress: bool,
    mut tap: Option<&mut Tap>,
    mut on_frame: impl FnMut(&FrameView, &Score),
) -> Result<RunSummary, LoopError> {
    let names = config.names();
    if config.opencv_threads > 0 {
        // process-wide: SIFT's workers, before the scorer's engine exists
        opencv::core::set_num_threads(config.opencv_threads)
            .map_err(|e| crate::reward::RewardError::Sift(e.into()))?;
    }
    let scorer = config.make_scorer()?;
    let mut lp = OnboardLoop::<S>::new(
        &names,
        config.make_policy()?,
        scorer,
        config.loop_settings(),
    )?;
    let mut clock = RealClock::new();
    let wait_ns = (config.source.wait_s * 1e9) as u64;
    let timeout = match config.source.on_missing {
        OnMissingSource::Wait => None,
        OnMissingSource::Exit => Some(wait_ns),
    };
    // the consumer attaches first, so the warm-up frame's keyframe reaches the map too
    let mapper = match sink {
        Some(sink) if config.mapper.enabled => Some(MapperThread::spawn::<S>(
            &names,
            config.mapper.buffer,
            sink,
        )?),
        _ => None,
    };
    let started = lp.start(&mut clock, timeout, stop);
    if let Err(e) = started {
        if let Some(m) = mapper {
            let _ = m.finish();
        }
        return Err(e);
    }

    let ticks = if config.seconds > 0.0 {
        Some((config.seconds * config.rate_hz).ceil() as u64)
    } else {
        None
    };
    let bar = if progress {
        let bar = match ticks {
            Some(n) => indicatif::ProgressBar::new(n),
            None => indicatif::ProgressBar::new_spinner(),
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} ticks  {msg}")
                .expect("static template"),
        );
        bar
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut trajectory =
        Vec::with_capacity(TRAJECTORY_CAPACITY.min(ticks.unwrap_or(u64::MAX) as usize + 1));
    let mut rate = FixedRate::new((1e9 / config.rate_hz) as u64, clock.now_ns());
    let mut interrupted = false;
    let mut done = 0u64;
    while ticks.is_none_or(|n| done < n) {
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        let out: TickOutcome = lp.run_tick(&mut clock, &mut rate, |frame, score| {
            if let Some(t) = tap.as_deref_mut() {
                t.frame(frame, score);
            }
            on_frame(frame, score)
        })?;
        if let Some(t) = tap.as_deref_mut() {
            t.agent(&*lp.policy);
            t.tick(lp.counters.ticks, &out);
        }
        if let Some(p) = out.pose {
            if trajectory.len() < trajectory.capacity() {
                trajectory.push(p);
            }
        }
        done += 1;
        // the status line is redrawn by indicatif's own rate limit, outside the tick's stages
        if done.is_multiple_of(5) {
            bar.set_position(done);
            bar.set_message(format!(
                "keyframes {}  misses {}  stale {}",
                lp.counters.keyframes, lp.counters.deadline_misses, lp.counters.stale_ticks
            ));
        }
    }
    bar.finish_and_clear();
    lp.stop(&clock)?;
    let (mapper, sink) = match mapper {
        Some(m) => {
            let (stats, sink) = m.finish()?;
            (Some(stats), Some(sink))
        }
        None => (None, None),
    };
    Ok(RunSummary {
        counters: lp.counters,
        stages: lp.histograms.summary(),
        mapper,
        sink,
        trajectory,
        policy: lp.policy.name(),
        scorer: lp.scorer.name(),
        interrupted,
    })
}
