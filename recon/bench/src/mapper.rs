//! The mapper's cost: optimisation iterations per second and the time to integrate a keyframe
//! (insertion + 10 iterations) at the rows asked for, on the CPU footprint path (the
//! default), on the CPU reference as the baseline in the same run, and on the GPU kernels of
//! the adapter present; buffer bytes and process RSS.
//! The map is synthetic (random Gaussians in front of the camera; the target image a render
//! of a perturbed copy, so the optimiser has real gradients to follow) or a saved `.ply`
//! ([`SavedMap`]: e.g. `vantage bench mapper-quality --save-map`'s dense capture).

use crate::{machine, Timing};
use anyhow::Result;
use glam::{Quat, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;
use vantage_recon::gaussians::{Camera, Gaussians, Splat};
use vantage_recon::gpu::GpuSplatter;
use vantage_recon::mapper::{rgb_to_u8, CpuPath, Mapper, MapperConfig};
use vantage_recon::sh::ShDegree;

#[derive(Debug, Clone, Serialize)]
pub struct MapperRow {
    /// `synthetic`, or the `.ply` the map was read from.
    pub map: String,
    pub size: u32,
    pub gaussians: usize,
    /// SH degree of the map's colour (0: view-independent).
    pub sh_degree: u32,
    pub backend: String,
    /// Iterations/s over the CPU reference's in the same run, on the same map and target.
    pub speedup_vs_reference: Option<f64>,
    pub iteration: Timing,
    pub iterations_per_s: f64,
    /// Footprint path: splat–pixel pairs evaluated per second of iteration, and the share of
    /// them that blended (the reference walks every pixel's whole tile list).
    pub pair_evaluations_per_s: Option<f64>,
    pub blended_share: Option<f64>,
    /// Insert one keyframe + 10 iterations, milliseconds.
    pub keyframe_integration_ms: f64,
    pub gpu_buffer_bytes: u64,
    /// Parameters and Adam moments at capacity.
    pub parameter_bytes: u64,
    pub rss_mib: f64,
}

/// The benchmark's flags, for `vantage-recon-bench` and `vantage bench mapper` alike.
#[derive(Debug, Clone, clap::Args)]
pub struct MapperArgs {
    /// Rows as SIZExGAUSSIANS, e.g. `--rows 128x20000,256x100000` (default: the command's).
    #[arg(long, value_delimiter = ',', value_parser = crate::parse_row)]
    pub rows: Vec<(u32, usize)>,
    /// Timed iterations per row.
    #[arg(long, default_value_t = 5)]
    pub iterations: usize,
    /// Leave out the GPU rows.
    #[arg(long)]
    pub no_gpu: bool,
    /// SH degrees of the map's colour (0–3), each a set of rows: `--sh-degrees 0,3`
    /// compares view-independent colour with 3DGS's degree 3 in the same run.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub sh_degrees: Vec<u32>,
    /// A saved map (3DGS `.ply`, e.g. `vantage bench mapper-quality --save-map`) timed as
    /// a row of its own, at `--map-size`.
    #[arg(long)]
    pub map: Option<std::path::PathBuf>,
    #[arg(long, default_value_t = 128)]
    pub map_size: u32,
}

impl MapperArgs {
    /// Runs the rows asked for, or `default_rows` when none were.
    pub fn run(&self, default_rows: &[(u32, usize)]) -> Result<MapperBench> {
        use anyhow::Context;
        let sh_degrees = self
            .sh_degrees
            .iter()
            .map(|&d| ShDegree::new(d))
            .collect::<Result<Vec<_>, _>>()
            .context("--sh-degrees")?;
        let saved = match &self.map {
            Some(path) => vec![SavedMap::read(path, self.map_size)?],
            None => Vec::new(),
        };
        let rows = if self.rows.is_empty() {
            default_rows
        } else {
            &self.rows
        };
        run(rows, self.iterations, !self.no_gpu, &sh_degrees, &saved)
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct MapperBench {
    pub machine: String,
    pub rows: Vec<MapperRow>,
}

fn rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .map(|l| l.to_string())
        })
        .and_then(|l| {
            l.split_whitespace()
                .nth(1)
                .and_then(|v| v.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

fn synthetic(n: usize, capacity: usize, degree: ShDegree, seed: u64) -> Gaussians {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut g = Gaussians::with_sh_degree(capacity, degree);
    for _ in 0..n {
        g.push(Splat {
            mean: Vec3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.5..1.5),
                rng.random_range(-2.0..2.0),
            ),
            scale: Vec3::splat(rng.random_range(0.01..0.05)),
            rotation: Quat::from_rotation_y(rng.random_range(0.0..6.0)),
            opacity: rng.random_range(0.2..0.9),
            colour: Vec3::new(rng.random(), rng.random(), rng.random()),
        });
    }
    let rest = degree.rest();
    for coeffs in &mut g.sh_rest {
        for c in &mut coeffs[..rest] {
            *c = Vec3::new(
                rng.random_range(-0.2..0.2),
                rng.random_range(-0.2..0.2),
                rng.random_range(-0.2..0.2),
            );
        }
    }
    g
}

/// A saved map to time at one frame size: the camera stands at the median of its means
/// (inside the room a capture mapped) looking along +x, level; the target is the map's render
/// from there, and the map timed is the same with its means moved by a seeded 1 cm
/// (so the optimiser has gradients to follow).
pub struct SavedMap {
    pub name: String,
    pub gaussians: Gaussians,
    pub size: u32,
}

impl SavedMap {
    /// Reads `path` (a 3DGS `.ply`).
    pub fn read(path: &std::path::Path, size: u32) -> Result<SavedMap> {
        use anyhow::Context;
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        // the header says how many it holds: read it once for the count
        let n = match vantage_recon::ply::read(&bytes, 0) {
            Err(vantage_recon::ply::PlyError::Capacity { got, .. }) => got,
            Ok(_) => anyhow::bail!("{} holds no Gaussians", path.display()),
            Err(e) => {
                return Err(e).with_context(|| format!("{} is not a 3DGS .ply", path.display()))
            }
        };
        let gaussians = vantage_recon::ply::read(&bytes, n * 2)?;
        Ok(SavedMap {
            name: path.display().to_string(),
            gaussians,
            size,
        })
    }

    fn camera(&self) -> Camera {
        let median = |axis: usize| {
            let mut v: Vec<f32> = self.gaussians.means.iter().map(|m| m[axis]).collect();
            v.sort_by(f32::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(0.0)
        };
        let eye = Vec3::new(median(0), median(1), median(2));
        let s = self.size;
        Camera::look_at(eye, eye + Vec3::X, s, s, 70f32.to_radians())
    }

    /// The map with every mean moved by up to 1 cm on each axis (seeded).
    fn perturbed(&self) -> Gaussians {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut g = self.gaussians.clone();
        for m in &mut g.means {
            *m += Vec3::new(
                rng.random_range(-0.01..0.01),
                rng.random_range(-0.01..0.01),
                rng.random_range(-0.01..0.01),
            );
        }
        g
    }
}

/// What one row times.
enum Case<'a> {
    Synthetic(u32, usize, ShDegree),
    Saved(&'a SavedMap),
}

/// `rows`: (size, Gaussians), each at every degree of `sh_degrees`, then each of `saved`;
/// `iterations` timed per row.
pub fn run(
    rows: &[(u32, usize)],
    iterations: usize,
    gpu: bool,
    sh_degrees: &[ShDegree],
    saved: &[SavedMap],
) -> Result<MapperBench> {
    let mut out = Vec::new();
    // one device for every GPU row
    let device = if gpu {
        Some(vantage_gpu::Gpu::new()?)
    } else {
        None
    };
    let cases = rows
        .iter()
        .flat_map(|&(size, n)| sh_degrees.iter().map(move |&d| Case::Synthetic(size, n, d)))
        .chain(saved.iter().map(Case::Saved));
    for case in cases {
        let (size, n, sh_degree, cam, name) = match &case {
            &Case::Synthetic(size, n, d) => {
                let eye = Vec3::new(0.0, 0.0, 5.0);
                let cam = Camera::look_at(eye, Vec3::ZERO, size, size, 70f32.to_radians());
                (size, n, d, cam, "synthetic".to_string())
            }
            Case::Saved(m) => (
                m.size,
                m.gaussians.len(),
                m.gaussians.sh_degree,
                m.camera(),
                m.name.clone(),
            ),
        };
        let mut backends = vec![(false, CpuPath::Reference), (false, CpuPath::Footprint)];
        if gpu {
            backends.push((true, CpuPath::Footprint));
        }
        let mut reference_ips = None;
        for (on_gpu, cpu_path) in backends {
            let config = MapperConfig {
                capacity: n * 2,
                prune_every: u32::MAX,
                sh_degree,
                cpu_path,
                ..MapperConfig::default()
            };
            let mut mapper = match (&device, on_gpu) {
                (Some(d), true) => Mapper::with_gpu(
                    config,
                    GpuSplatter::with_device(d, n * 2, size, size, n * 2 * 16)?,
                ),
                _ => Mapper::new(config),
            };
            // target: one map rendered; then another (or the same moved) is timed
            let mut target_map = Mapper::new(config);
            let (truth, timed) = match &case {
                Case::Synthetic(..) => (
                    synthetic(n, n * 2, sh_degree, 1),
                    synthetic(n, n * 2, sh_degree, 2),
                ),
                Case::Saved(m) => (m.gaussians.clone(), m.perturbed()),
            };
            *target_map.gaussians_mut() = truth;
            let target = rgb_to_u8(&target_map.render(&cam).colour);
            *mapper.gaussians_mut() = timed;
            let t0 = Instant::now();
            mapper.insert_keyframe(&target, None, cam);
            mapper.iterate(10);
            let integration = t0.elapsed().as_secs_f64() * 1e3;
            let before = mapper.stats;
            let mut samples = Vec::new();
            for _ in 0..iterations {
                let t = Instant::now();
                mapper.step();
                samples.push(t.elapsed().as_secs_f64() * 1e3);
            }
            let timed_s: f64 = samples.iter().sum::<f64>() / 1e3;
            let evaluated = mapper.stats.pairs_evaluated - before.pairs_evaluated;
            let blended = mapper.stats.pairs_blended - before.pairs_blended;
            let counted = !on_gpu && cpu_path == CpuPath::Footprint && evaluated > 0;
            let iteration = Timing::of(samples);
            let iterations_per_s = 1e3 / iteration.mean_ms.max(1e-9);
            let is_reference = !on_gpu && cpu_path == CpuPath::Reference;
            if is_reference {
                reference_ips = Some(iterations_per_s);
            }
            out.push(MapperRow {
                map: name.clone(),
                size,
                gaussians: mapper.gaussians.len(),
                sh_degree: sh_degree.get(),
                backend: mapper.backend(),
                speedup_vs_reference: reference_ips
                    .filter(|_| !is_reference)
                    .map(|r| iterations_per_s / r),
                iterations_per_s,
                pair_evaluations_per_s: counted.then(|| evaluated as f64 / timed_s.max(1e-9)),
                blended_share: counted.then(|| blended as f64 / evaluated as f64),
                iteration,
                keyframe_integration_ms: integration,
                gpu_buffer_bytes: mapper.gpu_buffer_bytes(),
                parameter_bytes: mapper.parameter_bytes(),
                rss_mib: rss_mib(),
            });
        }
    }
    Ok(MapperBench {
        machine: machine(),
        rows: out,
    })
}

pub fn table(b: &MapperBench) -> String {
    let mut s = format!("Mapper, {}\n", b.machine);
    s += &format!(
        "{:<6} {:>9} {:>3} {:<44} {:>10} {:>10} {:>8} {:>12} {:>9} {:>9} {:>8}  {}\n",
        "size",
        "gaussians",
        "SH",
        "backend",
        "ms/iter",
        "iter/s",
        "vs ref",
        "keyframe ms",
        "GPU MiB",
        "map MiB",
        "RSS MiB",
        "map"
    );
    for r in &b.rows {
        s += &format!(
            "{:<6} {:>9} {:>3} {:<44} {:>10.1} {:>10.2} {:>8} {:>12.0} {:>9.1} {:>9.1} {:>8.0}  {}\n",
            format!("{}²", r.size),
            r.gaussians,
            r.sh_degree,
            r.backend,
            r.iteration.mean_ms,
            r.iterations_per_s,
            r.speedup_vs_reference
                .map_or("—".into(), |x| format!("{x:.1}×")),
            r.keyframe_integration_ms,
            r.gpu_buffer_bytes as f64 / 1048576.0,
            r.parameter_bytes as f64 / 1048576.0,
            r.rss_mib,
            r.map
        );
    }
    s
}
