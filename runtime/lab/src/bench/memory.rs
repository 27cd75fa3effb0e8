//! Resident memory of the loop process (and of the simulator beside it) over a long real-time
//! run, sampled from `/proc`: flat after warm-up means nothing grows per tick. The slope is a
//! least-squares fit over the samples after warm-up, in MiB per minute.

use super::loop_rates::{mapper_sink, spawn_sim, RowSetup};
use anyhow::{Context, Result};
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Serialize)]
pub struct MemoryRun {
    pub mapper: bool,
    pub seconds: f64,
    pub ticks: u64,
    pub keyframes: u64,
    pub deadline_misses: u64,
    /// (seconds since start, loop process RSS MiB, simulator process RSS MiB).
    pub samples: Vec<[f64; 3]>,
    /// Loop RSS at the first sample after warm-up, its peak, and at the end.
    pub loop_after_warmup_mib: f64,
    pub loop_peak_mib: f64,
    pub loop_end_mib: f64,
    pub loop_slope_mib_per_min: f64,
    pub sim_slope_mib_per_min: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct MemoryBench {
    pub machine: String,
    pub width: u32,
    pub height: u32,
    pub rate_hz: f64,
    pub sample_every_s: f64,
    pub warmup_s: f64,
    pub runs: Vec<MemoryRun>,
}

/// Resident set size of process `pid` ("self" for this one) in MiB, from `/proc/PID/status`.
pub fn rss_mib(pid: &str) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kib: f64 = status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kib / 1024.0)
}

/// Least-squares slope of y against x (0 with fewer than two distinct x).
pub fn slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    if points.len() < 2 {
        return 0.0;
    }
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x / n, b + y / n));
    let (sxy, sxx) = points.iter().fold((0.0, 0.0), |(a, b), (x, y)| {
        (a + (x - mx) * (y - my), b + (x - mx) * (x - mx))
    });
    if sxx > 0.0 {
        sxy / sxx
    } else {
        0.0
    }
}

pub fn run(
    size: (u32, u32),
    rate_hz: f64,
    seconds: f64,
    every_s: f64,
    mappers: &[bool],
) -> Result<MemoryBench> {
    let warmup_s = (seconds * 0.1).min(60.0);
    let mut runs = Vec::new();
    for &mapper in mappers {
        let prefix = format!("vantage-bench/memory/{}-{mapper}", std::process::id());
        let sim = spawn_sim(&prefix, size, rate_hz)?;
        let sim_pid = sim.0.id().to_string();
        let row = RowSetup {
            size,
            rate_hz,
            seconds,
            mapper,
        };
        let config = row.default_config(prefix);
        let samples = Arc::new(Mutex::new(Vec::new()));
        let done = Arc::new(AtomicBool::new(false));
        let sampler = {
            let (samples, done) = (samples.clone(), done.clone());
            std::thread::spawn(move || {
                let start = Instant::now();
                let mut next = Duration::ZERO;
                while !done.load(Ordering::Relaxed) {
                    if start.elapsed() >= next {
                        let t = start.elapsed().as_secs_f64();
                        let own = rss_mib("self").unwrap_or(f64::NAN);
                        let sim = rss_mib(&sim_pid).unwrap_or(f64::NAN);
                        samples.lock().expect("sampler lock").push([t, own, sim]);
                        next += Duration::from_secs_f64(every_s);
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
            })
        };
        let summary = vantage_runtime::run::run_real_time::<iceoryx2::prelude::ipc::Service>(
            &config,
            mapper_sink(mapper, &config),
            &AtomicBool::new(false),
            seconds >= 30.0,
            None,
            |_, _| {},
        )
        .with_context(|| format!("the loop, mapper {}", if mapper { "on" } else { "off" }));
        done.store(true, Ordering::Relaxed);
        let _ = sampler.join();
        let summary = summary?;
        let samples = std::mem::take(&mut *samples.lock().expect("sampler lock"));
        let after: Vec<&[f64; 3]> = samples.iter().filter(|s| s[0] >= warmup_s).collect();
        let fit = |k: usize| {
            let pts: Vec<(f64, f64)> = after
                .iter()
                .filter(|s| s[k].is_finite())
                .map(|s| (s[0] / 60.0, s[k]))
                .collect();
            slope(&pts)
        };
        runs.push(MemoryRun {
            mapper,
            seconds,
            ticks: summary.counters.ticks,
            keyframes: summary.counters.keyframes,
            deadline_misses: summary.counters.deadline_misses,
            loop_after_warmup_mib: after.first().map_or(f64::NAN, |s| s[1]),
            loop_peak_mib: samples.iter().map(|s| s[1]).fold(f64::NAN, f64::max),
            loop_end_mib: samples.last().map_or(f64::NAN, |s| s[1]),
            loop_slope_mib_per_min: fit(1),
            sim_slope_mib_per_min: fit(2),
            samples,
        });
    }
    Ok(MemoryBench {
        machine: super::machine(),
        width: size.0,
        height: size.1,
        rate_hz,
        sample_every_s: every_s,
        warmup_s,
        runs,
    })
}

pub fn table(b: &MemoryBench) -> String {
    let mut s = format!(
        "machine: {}; {}x{} at {} Hz, RSS sampled every {} s, slope after {:.0} s warm-up\n\
         {:<7} {:>8} {:>7} {:>10} {:>14} {:>10} {:>9} {:>16} {:>16}\n",
        b.machine,
        b.width,
        b.height,
        b.rate_hz,
        b.sample_every_s,
        b.warmup_s,
        "mapper",
        "seconds",
        "ticks",
        "keyframes",
        "after warm-up",
        "peak",
        "end",
        "loop MiB/min",
        "sim MiB/min"
    );
    for r in &b.runs {
        s += &format!(
            "{:<7} {:>8.0} {:>7} {:>10} {:>14.1} {:>10.1} {:>9.1} {:>16.3} {:>16.3}\n",
            if r.mapper { "on" } else { "off" },
            r.seconds,
            r.ticks,
            r.keyframes,
            r.loop_after_warmup_mib,
            r.loop_peak_mib,
            r.loop_end_mib,
            r.loop_slope_mib_per_min,
            r.sim_slope_mib_per_min
        );
    }
    s += "RSS in MiB of the loop process; slopes are least-squares fits over the samples after warm-up\n";
    s
}

/// One panel per run: loop and simulator RSS (MiB) against minutes.
pub fn plot(path: &std::path::Path, b: &MemoryBench) -> Result<()> {
    let panels: Vec<crate::chart::Panel> = b
        .runs
        .iter()
        .map(|r| crate::chart::Panel {
            title: format!(
                "resident memory, mapper {}",
                if r.mapper { "on" } else { "off" }
            ),
            x: crate::chart::Axis::linear("time (minutes)"),
            y: crate::chart::Axis::linear("RSS (MiB)"),
            lines: vec![
                (
                    "loop".into(),
                    r.samples.iter().map(|s| (s[0] / 60.0, s[1])).collect(),
                ),
                (
                    "sim".into(),
                    r.samples.iter().map(|s| (s[0] / 60.0, s[2])).collect(),
                ),
            ],
        })
        .collect();
    crate::chart::multi_png(path, &panels, panels.len().max(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_of_a_line_and_of_flat_noise() {
        let line: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, 3.0 + 0.5 * i as f64)).collect();
        assert!((slope(&line) - 0.5).abs() < 1e-12);
        let flat = [(0.0, 1.0), (1.0, 2.0), (2.0, 1.0), (3.0, 2.0), (4.0, 1.5)];
        assert!(slope(&flat).abs() < 0.11);
        assert_eq!(slope(&[(1.0, 5.0)]), 0.0);
    }

    #[test]
    fn reads_this_process_rss() {
        let mib = rss_mib("self").expect("/proc/self/status has VmRSS");
        assert!(mib > 1.0 && mib < 100_000.0, "{mib}");
        assert!(rss_mib("999999999").is_none());
    }
}
