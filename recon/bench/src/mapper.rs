//! The mapper's cost: optimisation iterations per second and the time to integrate a keyframe
//! (insertion + 10 iterations) at the rows asked for, on the CPU footprint path (the
//! default), on the CPU reference as the baseline in the same run, and on the GPU kernels of
//! the adapter present; buffer bytes and process RSS.
//! The map is synthetic (random Gaussians in front of the camera); the target image is a
//! render of a perturbed copy, so the optimiser has real gradients to follow.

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

/// `rows`: (size, Gaussians), each at every degree of `sh_degrees`; `iterations` timed per
/// row.
pub fn run(
    rows: &[(u32, usize)],
    iterations: usize,
    gpu: bool,
    sh_degrees: &[ShDegree],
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
        .flat_map(|&(size, n)| sh_degrees.iter().map(move |&d| (size, n, d)));
    for (size, n, sh_degree) in cases {
        let cam = Camera::look_at(
            Vec3::new(0.0, 0.0, 5.0),
            Vec3::ZERO,
            size,
            size,
            70f32.to_radians(),
        );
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
            // target: the map perturbed, rendered; then the map itself
            let mut target_map = Mapper::new(config);
            *target_map.gaussians_mut() = synthetic(n, n * 2, sh_degree, 1);
            let target = rgb_to_u8(&target_map.render(&cam).colour);
            *mapper.gaussians_mut() = synthetic(n, n * 2, sh_degree, 2);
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
        "{:<6} {:>9} {:>3} {:<44} {:>10} {:>10} {:>8} {:>12} {:>9} {:>9} {:>8}\n",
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
        "RSS MiB"
    );
    for r in &b.rows {
        s += &format!(
            "{:<6} {:>9} {:>3} {:<44} {:>10.1} {:>10.2} {:>8} {:>12.0} {:>9.1} {:>9.1} {:>8.0}\n",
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
            r.rss_mib
        );
    }
    s
}
