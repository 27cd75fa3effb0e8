//! `vantage bench`: each benchmark prints a table and writes JSON (some a PNG beside it).

use anyhow::Result;
use clap::Subcommand;
use serde::Serialize;
use std::path::Path;
use std::path::PathBuf;
use vantage_runtime::files::write_atomic;

#[derive(Subcommand)]
pub enum BenchWhich {
    /// SIFT detect + match at 128², 256², 640×480, OpenCV single-threaded and default.
    Sift {
        /// Timed repetitions per row.
        #[arg(long, default_value_t = 30)]
        repetitions: usize,
        /// Three repetitions: checks that the benchmark runs (CI), times mean little.
        #[arg(long)]
        quick: bool,
        /// JSON output.
        #[arg(short, long, default_value = "bench-sift.json")]
        output: PathBuf,
    },
    /// Mapper iterations/s and keyframe integration, CPU reference and GPU kernels.
    Mapper {
        #[command(flatten)]
        bench: vantage_lab::bench::mapper::MapperArgs,
        /// One small row, one iteration: checks that the benchmark runs (CI).
        #[arg(long)]
        quick: bool,
        #[arg(short, long, default_value = "bench-mapper.json")]
        output: PathBuf,
    },
    /// The mapper's fidelity and wall time on the dense capture of procedural room 7:
    /// training views, interpolated views (every 8th held out of mapping), scene views
    /// scored over observed pixels; JSON with every view.
    MapperQuality {
        #[command(flatten)]
        settings: vantage_lab::bench::mapper_quality::QualitySettings,
        /// Writes each scene view here as `scene-NN.png`: map | truth | observed mask.
        #[arg(long)]
        images: Option<PathBuf>,
        /// Writes the final map here (3DGS `.ply`), for `vantage bench mapper --map`.
        #[arg(long)]
        save_map: Option<PathBuf>,
        /// 12 views at 64², 2 + 20 iterations: checks that the benchmark runs (CI).
        #[arg(long)]
        quick: bool,
        #[arg(short, long, default_value = "bench-mapper-quality.json")]
        output: PathBuf,
    },
    /// Frame transport between processes: iceoryx2 ipc vs a Unix socket vs a crossbeam
    /// channel (threads), 64 B to 4 MiB, payload untouched and touched; ratio to iceoryx2.
    Transport {
        /// Ping-pongs per size (a quarter of it for ≥ 1 MiB).
        #[arg(long, default_value_t = 2000)]
        iterations: usize,
        /// Two sizes, few iterations: checks that the benchmark runs (CI).
        #[arg(long)]
        quick: bool,
        #[arg(short, long, default_value = "bench-transport.json")]
        output: PathBuf,
    },
    /// The loop in real time against `vantage sim` over ipc at 128², 256², 640×480 and
    /// 10/30/60 Hz, mapper off and on: stage latencies, timestamp-to-action, deadline misses.
    Loop {
        /// Seconds per row.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// 128² at 10 Hz for 1.5 s, mapper off and on: checks that the benchmark runs (CI).
        #[arg(long)]
        quick: bool,
        #[arg(short, long, default_value = "bench-loop.json")]
        output: PathBuf,
        /// The learned policy the loop runs (greedy): a run folder or its policy.json.
        #[arg(long, default_value = vantage_lab::bench::loop_rates::DEFAULT_CHECKPOINT)]
        checkpoint: PathBuf,
        /// Frame sizes, e.g. `256x256,640x480` (default 128x128,256x256,640x480).
        #[arg(long, value_delimiter = ',', value_parser = parse_size)]
        sizes: Vec<(u32, u32)>,
        /// Loop rates in Hz, e.g. `10,30` (default 10,30,60).
        #[arg(long, value_delimiter = ',')]
        rates: Vec<f64>,
        /// Each row once more with the Rerun recording on (the tap, its logging thread, the
        /// map's logger), into FILE-<size>-<rate>hz-<mapper>.rrd beside FILE.
        #[arg(long, value_name = "FILE.rrd")]
        rerun: Option<PathBuf>,
        /// Any other key of the loop's configuration, as `vantage run --set` (repeatable), e.g.
        /// `--set reward.sift.engine=native` or `--set opencv_threads=0`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
    },
    /// Resident memory of the loop (and the simulator) over a long real-time run, mapper off
    /// and on: samples, peak, and the slope after warm-up (flat = no leak); JSON and PNG.
    Memory {
        /// Minutes per run.
        #[arg(long, default_value_t = 10.0)]
        minutes: f64,
        /// Seconds between RSS samples.
        #[arg(long, default_value_t = 5.0)]
        every: f64,
        /// Frame size (the mapper maps at a quarter of it).
        #[arg(long, default_value = "128x128", value_parser = parse_size)]
        size: (u32, u32),
        /// Only the run with the mapper on.
        #[arg(long)]
        mapper_only: bool,
        /// 3 s per run, sampled every 0.25 s: checks that the benchmark runs (CI).
        #[arg(long)]
        quick: bool,
        #[arg(short, long, default_value = "bench-memory.json")]
        output: PathBuf,
    },
    /// Simulator frames/s at 128², 256², 640×480 and lock-step environment steps/s (sim,
    /// bridge, loop, policy, reward; no PPO) for each per-step reward.
    Sim {
        /// Frames per size.
        #[arg(long, default_value_t = 200)]
        frames: usize,
        /// Environment steps per reward.
        #[arg(long, default_value_t = 256)]
        steps: u32,
        /// A few frames and steps: checks that the benchmark runs (CI).
        #[arg(long)]
        quick: bool,
        #[arg(short, long, default_value = "bench-sim.json")]
        output: PathBuf,
    },
    /// The chaos soak: the loop at 10 Hz, 256², mapper on, against `vantage sim` over ipc
    /// while a seeded injector kills the source, sends malformed frames and stray
    /// keyframes and stalls the mapper; then `vantage run` and `vantage train` killed
    /// mid-write. Prints a table, writes JSON and a PNG timeline beside it.
    Soak {
        /// Seconds of soak (default 600; --quick: 60).
        #[arg(long)]
        seconds: Option<f64>,
        /// One minute with every fault (what CI runs).
        #[arg(long)]
        quick: bool,
        /// Seed of the fault schedule.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Leave out the kills mid-write of `vantage run` and `vantage train`.
        #[arg(long)]
        no_kills_mid_write: bool,
        /// Folder for the kill-mid-write runs (default: a temp folder, removed after).
        #[arg(long)]
        work: Option<PathBuf>,
        /// The loop's `opencv_threads` (default: the loop's, 1; 0: OpenCV's own, every core).
        #[arg(long, value_parser = clap::value_parser!(i32).range(0..=64))]
        opencv_threads: Option<i32>,
        /// JSON output (default docs/bench-soak.json; --quick: target/bench-soak-quick.json).
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
    /// The other end of `bench transport` (started by it).
    #[command(hide = true)]
    TransportPeer {
        #[arg(long, value_enum)]
        kind: vantage_lab::bench::transport::Transport,
        #[arg(long)]
        name: String,
        #[arg(long)]
        bytes: usize,
        #[arg(long)]
        iterations: usize,
        #[arg(long)]
        touched: bool,
    },
}

pub fn run(which: BenchWhich) -> Result<()> {
    match which {
        BenchWhich::Sift {
            repetitions,
            quick,
            output,
        } => {
            let b = vantage_lab::bench::sift::run(if quick { 3 } else { repetitions })?;
            emit(&vantage_lab::bench::sift::table(&b), &b, &output)?;
        }
        BenchWhich::MapperQuality {
            settings,
            images,
            save_map,
            quick,
            output,
        } => {
            use vantage_lab::bench::mapper_quality;
            let s = if quick { settings.quick() } else { settings };
            let q = mapper_quality::run(s, images.as_deref(), save_map.as_deref())?;
            emit(&mapper_quality::table(&q), &q, &output)?;
        }
        BenchWhich::Transport {
            iterations,
            quick,
            output,
        } => {
            use vantage_lab::bench::transport;
            let sizes: &[usize] = if quick {
                &[64, 4 << 20]
            } else {
                &[64, 1 << 10, 16 << 10, 64 << 10, 256 << 10, 1 << 20, 4 << 20]
            };
            let b = transport::run(sizes, if quick { 40 } else { iterations })?;
            emit_plotted(&transport::table(&b), &b, &output, transport::plot)?;
        }
        BenchWhich::Loop {
            seconds,
            quick,
            output,
            checkpoint,
            sizes,
            rates,
            rerun,
            overrides,
        } => {
            use vantage_lab::bench::loop_rates;
            vantage_lab::bench::preload_malloc_count()?;
            let b = if quick {
                loop_rates::run(
                    &[(128, 128)],
                    &[10.0],
                    1.5,
                    &checkpoint,
                    rerun.as_deref(),
                    &overrides,
                )?
            } else {
                let sizes = if sizes.is_empty() {
                    vec![(128, 128), (256, 256), (640, 480)]
                } else {
                    sizes
                };
                let rates = if rates.is_empty() {
                    vec![10.0, 30.0, 60.0]
                } else {
                    rates
                };
                loop_rates::run(
                    &sizes,
                    &rates,
                    seconds,
                    &checkpoint,
                    rerun.as_deref(),
                    &overrides,
                )?
            };
            emit(&loop_rates::table(&b), &b, &output)?;
            let png = output.with_file_name(format!(
                "{}-stages.png",
                output.file_stem().unwrap_or_default().to_string_lossy()
            ));
            loop_rates::plot_stages(&png, &b, 10.0)?;
            println!("written to {} and {}", output.display(), png.display());
        }
        BenchWhich::Memory {
            minutes,
            every,
            size,
            mapper_only,
            quick,
            output,
        } => {
            use vantage_lab::bench::memory;
            let mappers: &[bool] = if mapper_only { &[true] } else { &[false, true] };
            let b = if quick {
                memory::run(size, 10.0, 3.0, 0.25, mappers)?
            } else {
                memory::run(size, 10.0, minutes * 60.0, every, mappers)?
            };
            emit_plotted(&memory::table(&b), &b, &output, memory::plot)?;
        }
        BenchWhich::Sim {
            frames,
            steps,
            quick,
            output,
        } => {
            use vantage_lab::bench::sim;
            let b = if quick {
                sim::run(&[(128, 128)], 5, 6)?
            } else {
                sim::run(&[(128, 128), (256, 256), (640, 480)], frames, steps)?
            };
            emit(&sim::table(&b), &b, &output)?;
        }
        BenchWhich::Soak {
            seconds,
            quick,
            seed,
            no_kills_mid_write,
            work,
            opencv_threads,
            output,
        } => {
            use vantage_lab::bench::soak::{self, SoakSettings};
            let mut s = if quick {
                SoakSettings::quick()
            } else {
                SoakSettings::full()
            };
            if let Some(v) = seconds {
                anyhow::ensure!(
                    v >= 20.0,
                    "--seconds {v}: a soak needs at least 20 s (a source kill, a recovery and the stall)"
                );
                s.seconds = v;
            }
            s.seed = seed;
            s.kills_mid_write = !no_kills_mid_write;
            if let Some(n) = opencv_threads {
                s.opencv_threads = n;
            }
            let r = soak::run(&s, work.as_deref())?;
            let output = output.unwrap_or_else(|| soak::default_output(quick));
            emit_plotted(&soak::table(&r), &r, &output, soak::plot)?;
        }
        BenchWhich::TransportPeer {
            kind,
            name,
            bytes,
            iterations,
            touched,
        } => vantage_lab::bench::transport::peer(kind, &name, bytes, iterations, touched)?,
        BenchWhich::Mapper {
            mut bench,
            quick,
            output,
        } => {
            if quick {
                (bench.rows, bench.iterations) = (vec![(64, 1000)], 1);
            }
            let b = bench.run(&[(128, 10_000), (256, 10_000), (128, 100_000), (256, 100_000)])?;
            emit(&vantage_lab::bench::mapper::table(&b), &b, &output)?;
        }
    }
    Ok(())
}

/// Prints a benchmark's table and writes its JSON to `output` (atomically).
fn emit<T: Serialize>(table: &str, bench: &T, output: &Path) -> Result<()> {
    print!("{table}");
    Ok(write_atomic(
        output,
        serde_json::to_string_pretty(bench)?.as_bytes(),
    )?)
}

/// [`emit`], and the chart beside the JSON (same name, `.png`).
fn emit_plotted<T: Serialize>(
    table: &str,
    bench: &T,
    output: &Path,
    plot: impl FnOnce(&Path, &T) -> anyhow::Result<()>,
) -> Result<()> {
    emit(table, bench, output)?;
    let png = output.with_extension("png");
    plot(&png, bench)?;
    println!("written to {} and {}", output.display(), png.display());
    Ok(())
}

/// `WIDTHxHEIGHT`, e.g. `256x256`.
fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("size {s:?}: expected WIDTHxHEIGHT, e.g. 256x256");
    let (w, h) = s.split_once('x').ok_or_else(bad)?;
    let (w, h): (u32, u32) = (
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    );
    if w == 0 || h == 0 {
        return Err(bad());
    }
    Ok((w, h))
}
