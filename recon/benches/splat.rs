//! Micro-benchmarks of the CPU reference pipeline, one kernel at a time, at the sizes the
//! mapper runs in the demo (64²) and in evaluation (128²), 2,000 seeded Gaussians in front of
//! the camera. `cargo bench -p vantage-recon`; `cargo test --benches` runs each once.
//! Rasterize and backward run in `cpu::BANDS` bands on threads; `…_1band` is the same kernel
//! on one thread, the baseline in the same run; `…_footprint` is the fast path the mapper
//! runs (`cpu::footprint`) on every core, against the reference in the same run, and
//! `…_footprint_1thread` the same on one thread.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use glam::{Quat, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use vantage_recon::adam::{Adam, LearningRates};
use vantage_recon::cpu::footprint::Pipeline;
use vantage_recon::cpu::{
    backward_in_bands, bin_tiles, project, rasterize, rasterize_in_bands, Cutoffs, Pass,
    PixelGrads, Projected, Rendered, Threads, Tiles, BANDS,
};
use vantage_recon::gaussians::{Camera, Gaussians, Grads, Splat};
use vantage_recon::loss::{loss, LossConfig};

fn scene(n: usize, seed: u64) -> Gaussians {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut g = Gaussians::with_capacity(n);
    for _ in 0..n {
        g.push(Splat {
            mean: Vec3::new(
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.5..1.5),
                rng.random_range(2.0..5.0),
            ),
            scale: Vec3::splat(rng.random_range(0.02..0.1)),
            rotation: Quat::from_rotation_y(rng.random_range(0.0..3.0)),
            opacity: rng.random_range(0.2..0.9),
            colour: Vec3::new(rng.random(), rng.random(), rng.random()),
        });
    }
    g
}

fn kernels(c: &mut Criterion) {
    let cutoffs = Cutoffs::default();
    let g = scene(2_000, 7);
    for size in [64u32, 128] {
        let camera = Camera::look_at(Vec3::ZERO, Vec3::Z, size, size, 90f32.to_radians());
        let (mut splats, mut tiles, mut rendered) = (
            Vec::<Projected>::new(),
            Tiles::default(),
            Rendered::default(),
        );
        // the inputs of the later kernels, whichever of the benchmarks a filter selects
        project(&g, &camera, &cutoffs, &mut splats);
        bin_tiles(&splats, size, size, &mut tiles);
        rasterize(
            Pass::new(&splats, &tiles, Vec3::ZERO, &cutoffs),
            size,
            size,
            &mut rendered,
        );
        let mut group = c.benchmark_group(format!("splat_cpu_{size}px_2000g"));
        group.sample_size(20);
        group.bench_function(BenchmarkId::from_parameter("project"), |b| {
            b.iter(|| project(black_box(&g), &camera, &cutoffs, &mut splats))
        });
        group.bench_function(BenchmarkId::from_parameter("bin_tiles"), |b| {
            b.iter(|| bin_tiles(black_box(&splats), size, size, &mut tiles))
        });
        let pass = Pass::new(&splats, &tiles, Vec3::ZERO, &cutoffs);
        for (name, bands) in [("rasterize_1band", 1), ("rasterize", BANDS)] {
            group.bench_function(BenchmarkId::from_parameter(name), |b| {
                b.iter(|| rasterize_in_bands(pass, size, size, bands, &mut rendered))
            });
        }
        let mut pipelines = [
            ("footprint_1thread", Pipeline::new(Threads::ONE)),
            ("footprint", Pipeline::new(Threads::all())),
        ];
        for (name, fast) in &mut pipelines {
            group.bench_function(
                BenchmarkId::from_parameter(format!("rasterize_{name}")),
                |b| b.iter(|| fast.rasterize(pass, size, size, &mut rendered)),
            );
        }
        let target = vec![Vec3::splat(0.5); (size * size) as usize];
        let mut pixel_grads = PixelGrads::default();
        let config = LossConfig::default();
        loss(&rendered, &target, None, &config, &mut pixel_grads);
        group.bench_function(BenchmarkId::from_parameter("loss_l1_dssim"), |b| {
            b.iter(|| loss(&rendered, &target, None, &config, &mut pixel_grads))
        });
        let mut grads = Grads::default();
        for (name, bands) in [("backward_1band", 1), ("backward", BANDS)] {
            group.bench_function(BenchmarkId::from_parameter(name), |b| {
                b.iter(|| {
                    grads.clear(g.len());
                    backward_in_bands(
                        &g,
                        &camera,
                        pass,
                        &rendered,
                        &pixel_grads,
                        bands,
                        &mut grads,
                    )
                })
            });
        }
        for (name, fast) in &mut pipelines {
            group.bench_function(
                BenchmarkId::from_parameter(format!("backward_{name}")),
                |b| {
                    b.iter(|| {
                        grads.clear(g.len());
                        fast.backward(&g, &camera, pass, &rendered, &pixel_grads, &mut grads)
                    })
                },
            );
        }
        let mut params = g.clone();
        let mut adam = Adam::new(LearningRates::default());
        group.bench_function(BenchmarkId::from_parameter("adam_step"), |b| {
            b.iter(|| adam.step(&mut params, &grads))
        });
        group.finish();
    }
}

criterion_group!(benches, kernels);
criterion_main!(benches);
