//! The GPU forward kernels against the CPU reference on random scenes (lavapipe here, any
//! adapter elsewhere): colour, depth, alpha and final transmittance agree within 1e-4
//! relative (|gpu − cpu| ≤ 1e-4 · max(1, |cpu|)), and the last contributor is the same;
//! gradients and Adam likewise. Scenes at SH degree 0 (view-independent colour) and 3.

use glam::{Quat, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vantage_recon::cpu::*;
use vantage_recon::gaussians::{Camera, Gaussians, Splat};
use vantage_recon::gpu::GpuSplatter;
use vantage_testkit::gaussians::random_pixel_grads;
use vantage_testkit::gaussians::{place_beside, random_gaussians, reference_render, SceneSpec};

/// `n` random Gaussians; above degree 0 the SH bands 1–3 are random too (±0.3).
fn random_scene(seed: u64, n: usize, degree: u32) -> Gaussians {
    let spec = SceneSpec {
        half_extent: Vec3::new(1.5, 1.0, 1.5),
        scale: 0.02..0.2,
        aspect: None,
        rotation: 3.0,
        opacity: 0.05..0.99,
        colour: None,
        sh_rest: 0.3,
        sh_grey: false,
    };
    random_gaussians(seed, n, degree, &spec)
}

/// A 70° camera at `eye` looking at the origin.
fn view(eye: Vec3, w: u32, h: u32) -> Camera {
    Camera::look_at(eye, Vec3::ZERO, w, h, 70f32.to_radians())
}

/// The background the comparisons render over.
const BG: Vec3 = Vec3::new(0.1, 0.2, 0.3);

/// A splatter on the test device for `capacity` Gaussians, frames up to `w × h` and
/// `intersections` tile-splat pairs.
fn splatter(capacity: usize, (w, h): (u32, u32), intersections: usize) -> GpuSplatter {
    vantage_testkit::xdg();
    GpuSplatter::with_device(&vantage_testkit::gpu(), capacity, w, h, intersections).unwrap()
}

#[test]
fn gpu_forward_matches_the_cpu_reference() {
    let mut gpu = splatter(2000, (64, 64), 1 << 16);
    println!("adapter: {}", gpu.adapter);
    for (seed, n, w, h, degree) in [
        (1u64, 300usize, 64u32, 48u32, 0u32),
        (2, 1000, 64, 64, 0),
        (3, 50, 40, 24, 0),
        (7, 300, 64, 48, 3),
        (8, 300, 48, 48, 1),
    ] {
        let mut g = random_scene(seed, n, degree);
        let cam = view(Vec3::new(0.4, 0.3, 4.0), w, h);
        // some beside the view, where the projection's tangent is clamped
        place_beside(&mut g, &cam, n / 10, 0.2..2.0, seed);
        let cutoffs = Cutoffs::default();
        let (_, tiles, cpu) = reference_render(&g, &cam, BG, &cutoffs);
        let mut out = Rendered::default();
        gpu.render(&g, &cam, &cutoffs, BG, &mut out).unwrap();
        let rel = |a: f32, b: f32| (a - b).abs() / b.abs().max(1.0);
        let mut worst = 0.0f32;
        for i in 0..(w * h) as usize {
            for c in 0..3 {
                worst = worst.max(rel(out.colour[i][c], cpu.colour[i][c]));
            }
            worst = worst.max(rel(out.depth[i], cpu.depth[i]));
            worst = worst.max(rel(out.alpha[i], cpu.alpha[i]));
            worst = worst.max(rel(out.final_t[i], cpu.final_t[i]));
            assert_eq!(
                out.last[i], cpu.last[i],
                "seed {seed}: last contributor at pixel {i}"
            );
        }
        println!(
            "seed {seed}: {n} Gaussians, SH degree {degree}, {} intersections, worst relative difference {worst:.2e}",
            tiles.lists.len()
        );
        assert!(worst <= 1e-4, "seed {seed}: {worst}");
        assert!(cpu.alpha.iter().any(|a| *a > 0.5), "the scene is visible");
    }
}

#[test]
fn gpu_gradients_match_the_cpu_reference() {
    use vantage_recon::gaussians::Grads;
    let mut gpu = splatter(2000, (64, 64), 1 << 16);
    for (seed, n, w, h, degree) in [
        (4u64, 200usize, 48u32, 40u32, 0u32),
        (5, 800, 64, 64, 0),
        (9, 200, 48, 40, 3),
        (10, 200, 48, 40, 2),
    ] {
        let mut g = random_scene(seed, n, degree);
        let cam = view(Vec3::new(-0.3, 0.2, 4.0), w, h);
        place_beside(&mut g, &cam, n / 10, 0.2..2.0, seed);
        let cutoffs = Cutoffs::default();
        let dl = random_pixel_grads(seed + 10, (w * h) as usize, 0.2);
        let (splats, tiles, cpu_r) = reference_render(&g, &cam, BG, &cutoffs);
        let mut cpu = Grads::zeros(n);
        backward(
            &g,
            &cam,
            Pass::new(&splats, &tiles, BG, &cutoffs),
            &cpu_r,
            &dl,
            &mut cpu,
        );
        let mut out = Rendered::default();
        gpu.render(&g, &cam, &cutoffs, BG, &mut out).unwrap();
        let mut got = Grads::default();
        gpu.backward(&dl, &mut got).unwrap();
        let per = g.parameters_per_gaussian();
        let (pairs, scale) = vantage_testkit::gaussians::gradient_pairs(&g, &got, &cpu);
        let mut worst = 0.0f32;
        for (k, a, b) in pairs {
            let err = (a - b).abs() / (b.abs() + 1e-4 * scale);
            worst = worst.max(err);
            assert!(
                err <= 1e-3,
                "seed {seed}, parameter {k} (gaussian {}, field {}): gpu {a}, cpu {b}",
                k / per,
                k % per
            );
        }
        if degree > 0 {
            assert!(
                cpu.sh_rest.iter().any(|c| c[0].length() > 0.0),
                "seed {seed}: SH bands get gradients"
            );
        }
        println!("seed {seed}: {n} Gaussians, SH degree {degree}, worst |gpu − cpu| / (|cpu| + 1e-4·max|cpu|) = {worst:.2e} (max |cpu| {scale:.3})");
    }
}

/// The sort is sized on the GPU (indirect dispatch, no mid-frame read-back); a frame with
/// more intersections than the splatter was built for is refused with a clear error, and the
/// next frame that fits renders as the CPU reference does.
#[test]
fn too_many_intersections_are_refused_and_the_splatter_recovers() {
    let mut gpu = splatter(2000, (64, 64), 256);
    let cam = view(Vec3::new(0.4, 0.3, 4.0), 64, 64);
    let cutoffs = Cutoffs::default();
    let mut out = Rendered::default();
    let big = random_scene(2, 1000, 0);
    let err = gpu
        .render(&big, &cam, &cutoffs, Vec3::ZERO, &mut out)
        .unwrap_err();
    assert!(
        matches!(err, vantage_recon::gpu::GpuError::Intersections { capacity: 256, got } if got > 256),
        "{err}"
    );
    assert!(err.to_string().contains("max_intersections"), "{err}");
    let small = random_scene(3, 50, 0);
    let mut splats = Vec::new();
    project(&small, &cam, &cutoffs, &mut splats);
    let mut tiles = Tiles::default();
    bin_tiles(&splats, 64, 64, &mut tiles);
    assert!(tiles.lists.len() <= 256, "{}", tiles.lists.len());
    let mut cpu = Rendered::default();
    rasterize(
        Pass::new(&splats, &tiles, Vec3::ZERO, &cutoffs),
        64,
        64,
        &mut cpu,
    );
    gpu.render(&small, &cam, &cutoffs, Vec3::ZERO, &mut out)
        .unwrap();
    for i in 0..64 * 64 {
        assert!(
            (out.colour[i] - cpu.colour[i]).abs().max_element() < 1e-4,
            "pixel {i}"
        );
        assert_eq!(out.last[i], cpu.last[i], "pixel {i}");
    }
}

/// Adam on the GPU against the CPU Adam fed the same (GPU) gradients, over four steps with
/// Gaussians removed after the second (moments follow) and added after the third (their
/// moments start at zero): every parameter within 1e-5, at SH degree 0 and 3 (one splatter
/// for both: the SH buffers grow, and the second map's fresh optimiser starts from zero
/// moments, not the first map's).
#[test]
fn gpu_adam_matches_the_cpu_adam_through_removals_and_additions() {
    let mut gpu = splatter(400, (48, 48), 1 << 15);
    for degree in [0, 3] {
        adam_steps_match(&mut gpu, degree);
    }
}

fn adam_steps_match(gpu: &mut GpuSplatter, degree: u32) {
    use vantage_recon::adam::{Adam, LearningRates};
    use vantage_recon::gaussians::Grads;
    let mut on_gpu = random_scene(6, 300, degree);
    on_gpu.capacity = 400;
    let mut on_cpu = on_gpu.clone();
    let (mut adam_gpu, mut adam_cpu) = (
        Adam::new(LearningRates::default()),
        Adam::new(LearningRates::default()),
    );
    let cam = view(Vec3::new(0.4, 0.3, 4.0), 48, 48);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut out = Rendered::default();
    let mut grads = Grads::default();
    let mut worst = 0.0f32;
    for step in 0..4 {
        gpu.render(&on_gpu, &cam, &Cutoffs::default(), Vec3::ZERO, &mut out)
            .unwrap();
        let dl = PixelGrads {
            colour: (0..48 * 48)
                .map(|_| Vec3::new(rng.random_range(-1.0..1.0), rng.random(), -0.5) / 2304.0)
                .collect(),
            depth: (0..48 * 48)
                .map(|_| rng.random_range(-1e-4..1e-4))
                .collect(),
        };
        gpu.backward_adam(&dl, &mut adam_gpu, &mut on_gpu, Some(&mut grads))
            .unwrap();
        adam_cpu.step(&mut on_cpu, &grads);
        assert!(
            grads.means.iter().any(|g| g.length() > 0.0),
            "step {step} has gradients"
        );
        for k in 0..on_cpu.parameter_count() {
            let (a, b) = (*on_gpu.parameter_mut(k), *on_cpu.parameter_mut(k));
            worst = worst.max((a - b).abs());
        }
        assert!(worst <= 1e-5, "degree {degree}, step {step}: {worst}");
        if step == 1 {
            let keep: Vec<bool> = (0..on_gpu.len()).map(|i| i % 3 != 0).collect();
            on_gpu.retain(&keep);
            on_cpu.retain(&keep);
            adam_cpu.retain(&keep);
            gpu.retain_moments(&keep).unwrap();
        }
        if step == 2 {
            for s in 0..20 {
                let splat = Splat {
                    mean: Vec3::new(s as f32 * 0.1 - 1.0, 0.2, 0.0),
                    scale: Vec3::splat(0.1),
                    rotation: Quat::IDENTITY,
                    opacity: 0.7,
                    colour: Vec3::new(0.9, 0.1, 0.2),
                };
                assert!(on_gpu.push(splat) && on_cpu.push(splat));
            }
        }
    }
    println!(
        "GPU Adam vs CPU Adam on the same gradients, SH degree {degree}, 4 steps: worst |Δ| {worst:.2e}"
    );
}
