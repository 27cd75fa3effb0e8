//! The incremental mapper on simulator keyframes (CPU reference pipeline): 8 anti-aliased
//! views (the simulator 4× supersampled) of a procedural room at 64², lock-step 300
//! iterations in all. The initial map is every keyframe inserted (Gaussians seeded from depth
//! and colour at every pixel) before any optimisation; measured (2026-12-17): 21.23 dB →
//! 32.43 dB; asserted +10 dB and ≥ 29 dB. Also: the same budget without depth, `.ply` round
//! trip and the divergence guard.

use glam::Vec3;
use vantage_recon::gaussians::Camera;
use vantage_recon::mapper::{rgb_from_u8, Mapper, MapperConfig};
use vantage_recon::metrics::psnr_u8;
use vantage_recon::ply;
use vantage_sim_bridge::sim::{Observation, SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::{Intrinsics, Pose, Primitive};

/// The mapper's camera for a full-size simulator view.
fn camera_of(pose: &Pose, k: &Intrinsics, width: u32, height: u32) -> Camera {
    vantage_runtime::keyframes::splat::camera_of(pose, k, width, height, 1)
}

fn views() -> (Simulator, Vec<Observation>) {
    std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    let mut sim = Simulator::new(
        &SceneSource::Procedural(7),
        SimConfig {
            width: 64,
            height: 64,
            // anti-aliased views (4× supersampled), as a camera integrates over each pixel
            supersample: 4,
            ..SimConfig::default()
        },
        2,
    )
    .unwrap();
    let mut out = Vec::new();
    let script = [
        Primitive::TurnLeft,
        Primitive::TurnLeft,
        Primitive::MoveForward,
    ];
    for i in 0..8 {
        out.push(sim.observe().unwrap());
        sim.step(script[i % script.len()]);
    }
    (sim, out)
}

fn mean_psnr(mapper: &mut Mapper, sim: &Simulator, obs: &[Observation]) -> f32 {
    let k = sim.config.intrinsics();
    obs.iter()
        .map(|o| {
            let r = mapper.render(&camera_of(&o.world_from_camera, &k, 64, 64));
            psnr_u8(&vantage_recon::mapper::rgb_to_u8(&r.colour), &o.rgb)
        })
        .sum::<f32>()
        / obs.len() as f32
}

/// The initial map (every keyframe inserted, nothing optimised) and the map after the
/// lock-step budget (25 iterations after each keyframe, 100 at the end = 300): mean PSNR at
/// the training views, the mapper, and iterations/s including insertion.
fn fit(with_depth: bool) -> (f32, f32, Mapper, f64) {
    let (sim, obs) = views();
    let k = sim.config.intrinsics();
    let config = MapperConfig {
        iterations_per_keyframe: 25,
        final_iterations: 100,
        ..MapperConfig::default()
    };
    fn depth(o: &Observation, with_depth: bool) -> Option<&[f32]> {
        with_depth.then_some(o.depth_m.as_slice())
    }
    let mut initial = Mapper::new(config);
    for o in &obs {
        initial.insert_keyframe(
            &o.rgb,
            depth(o, with_depth),
            camera_of(&o.world_from_camera, &k, 64, 64),
        );
    }
    let before = mean_psnr(&mut initial, &sim, &obs);
    let mut mapper = Mapper::new(config);
    let started = std::time::Instant::now();
    for o in &obs {
        mapper.insert_keyframe(
            &o.rgb,
            depth(o, with_depth),
            camera_of(&o.world_from_camera, &k, 64, 64),
        );
        mapper.iterate(config.iterations_per_keyframe);
    }
    mapper.iterate(config.final_iterations);
    let per_s = 300.0 / started.elapsed().as_secs_f64();
    assert_eq!(mapper.stats.iterations, 300);
    let after = mean_psnr(&mut mapper, &sim, &obs);
    (before, after, mapper, per_s)
}

#[test]
fn training_views_gain_ten_db_over_the_initial_map() {
    let (before, after, mapper, per_s) = fit(true);
    println!(
        "training-view PSNR: initial {before:.2} dB, after 300 iterations {after:.2} dB ({} Gaussians, {:?}); {per_s:.1} iterations/s including insertion (a figure, not asserted)",
        mapper.gaussians.len(),
        mapper.stats,
    );
    assert!(after >= before + 10.0, "{before:.2} → {after:.2} dB");
    assert!(after >= 29.0, "{before:.2} → {after:.2} dB");
}

/// Without depth the seeds start at random depths (1–5 m) and the map converges slower:
/// measured 17.90 → 24.22 dB after the same 300 iterations (32.43 with depth; figures in
/// recon/README.md).
#[test]
fn without_depth_the_same_budget_still_gains_six_db() {
    let (before, after, mapper, _) = fit(false);
    println!(
        "without depth: initial {before:.2} dB, after 300 iterations {after:.2} dB ({} Gaussians)",
        mapper.gaussians.len()
    );
    assert!(after >= before + 6.0, "{before:.2} → {after:.2} dB");
}

#[test]
fn ply_round_trip_and_divergence_guard() {
    let (sim, obs) = views();
    let k = sim.config.intrinsics();
    // at SH degree 3, so the 45 f_rest_* travel too
    let mut mapper = Mapper::new(MapperConfig {
        sh_degree: vantage_recon::sh::ShDegree::MAX,
        ..MapperConfig::default()
    });
    mapper.insert_keyframe(
        &obs[0].rgb,
        Some(&obs[0].depth_m),
        camera_of(&obs[0].world_from_camera, &k, 64, 64),
    );
    mapper.iterate(5);
    assert!(
        mapper.gaussians.sh_rest.iter().any(|c| c[14] != Vec3::ZERO),
        "five steps move the third band"
    );
    let bytes = ply::write(&mapper.gaussians);
    let back = ply::read(&bytes, mapper.gaussians.capacity).unwrap();
    assert_eq!(back.len(), mapper.gaussians.len());
    // same parameters up to the quaternion's storage order
    assert_eq!(back.means, mapper.gaussians.means);
    assert_eq!(back.rotations, mapper.gaussians.rotations);
    assert_eq!(back.sh_dc, mapper.gaussians.sh_dc);
    assert_eq!(back.sh_rest, mapper.gaussians.sh_rest);
    assert_eq!(back.sh_degree, mapper.gaussians.sh_degree);
    assert_eq!(back.opacity_logits, mapper.gaussians.opacity_logits);
    assert_eq!(back.log_scales, mapper.gaussians.log_scales);
    assert!(
        std::str::from_utf8(&bytes[..200])
            .unwrap_or("")
            .contains("property float f_dc_0")
            || String::from_utf8_lossy(&bytes[..400]).contains("property float f_dc_0")
    );
    assert!(ply::read(b"ply\nformat ascii 1.0\nend_header\n", 10).is_err());
    assert!(matches!(
        ply::read(&bytes, 3),
        Err(ply::PlyError::Capacity { .. })
    ));

    // a NaN parameter is removed after the next step, counted, never rendered
    let n = mapper.gaussians.len();
    mapper.gaussians_mut().means[3] = Vec3::NAN;
    mapper.gaussians_mut().log_scales[7].x = f32::INFINITY;
    mapper.iterate(1);
    assert_eq!(mapper.stats.diverged, 2);
    assert_eq!(mapper.gaussians.len(), n - 2 - mapper.stats.pruned as usize);
    let r = mapper.render(&camera_of(&obs[0].world_from_camera, &k, 64, 64));
    assert!(r.colour.iter().all(|c| c.is_finite()));
    let _ = rgb_from_u8(&obs[0].rgb);
}

/// The GPU kernels behind the same mapper follow the CPU reference: 3 keyframes, 10
/// iterations after each (lavapipe is slow: 1.1 iterations/s at this size, against 10.8 for
/// the CPU reference in release), the same seeded schedule; PSNRs agree within 0.3 dB.
#[test]
fn the_gpu_backed_mapper_follows_the_cpu_mapper() {
    let (sim, obs) = views();
    let obs = &obs[..3];
    let k = sim.config.intrinsics();
    let config = MapperConfig {
        iterations_per_keyframe: 10,
        ..MapperConfig::default()
    };
    let run = |mut mapper: Mapper| {
        for o in obs {
            mapper.insert_keyframe(
                &o.rgb,
                Some(&o.depth_m),
                camera_of(&o.world_from_camera, &k, 64, 64),
            );
            mapper.iterate(config.iterations_per_keyframe);
        }
        mapper
    };
    // the simulator's own device, shared (one device per process)
    let splatter = vantage_recon::gpu::GpuSplatter::with_device(
        sim.gpu(),
        config.capacity,
        64,
        64,
        config.capacity * 16,
    )
    .unwrap();
    let mut gpu = run(Mapper::with_gpu(config, splatter));
    let mut cpu = run(Mapper::new(config));
    let (g, c) = (
        mean_psnr(&mut gpu, &sim, obs),
        mean_psnr(&mut cpu, &sim, obs),
    );
    println!(
        "after 30 iterations: GPU mapper ({}) {g:.2} dB, CPU mapper {c:.2} dB",
        gpu.backend()
    );
    assert!(gpu.backend() != "cpu reference", "stayed on the GPU");
    assert!((g - c).abs() <= 0.3, "GPU {g:.2} vs CPU {c:.2} dB");
}
