//! The mapper's quality run: a scripted dense capture circling a procedural room (60
//! keyframes at 128², depth on), lock-step N iterations per keyframe and M at the end, then
//! PSNR and SSIM on the training views and on seeded held-out poses, with renders beside
//! ground truth as PNG:
//! `cargo run --release -p vantage-runtime --example mapper_quality -- [out-dir] [iters/kf]
//! [final] [log-scale lr] [insert stride] [densify every] [depth|no-depth] [supersample]
//! [SH degree]`.

use glam::Vec3;
use vantage_recon::loss::ssim_rgb;
use vantage_recon::mapper::{rgb_from_u8, rgb_to_u8, Mapper, MapperConfig};
use vantage_recon::metrics::psnr_u8;
use vantage_runtime::files::write_png_rgb;
use vantage_runtime::keyframes::splat::camera_of;
use vantage_sim_bridge::sim::agent::camera_pose;
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::Pose;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = std::path::PathBuf::from(args.first().cloned().unwrap_or("mapper-quality".into()));
    let per_kf: u32 = args.get(1).map_or(Ok(10), |s| s.parse())?;
    let final_its: u32 = args.get(2).map_or(Ok(200), |s| s.parse())?;
    let scale_lr: Option<f32> = args.get(3).map(|s| s.parse()).transpose()?;
    let stride: u32 = args.get(4).map_or(Ok(1), |s| s.parse())?;
    let densify_every: u32 = args.get(5).map_or(Ok(0), |s| s.parse())?;
    let with_depth = args.get(6).is_none_or(|s| s != "no-depth");
    let supersample: u32 = args.get(7).map_or(Ok(1), |s| s.parse())?;
    let sh_degree = vantage_recon::sh::ShDegree::new(args.get(8).map_or(Ok(0), |s| s.parse())?)?;
    let size = 128u32;
    std::fs::create_dir_all(&out)?;
    let sim = Simulator::new(
        &SceneSource::Procedural(7),
        SimConfig {
            width: size,
            height: size,
            supersample,
            ..SimConfig::default()
        },
        2,
    )?;
    let k = sim.config.intrinsics();
    // a circle of 60 views in the start room, 0.6 m around the start, looking outward and
    // sideways in turn
    let c = sim.pose().translation();
    let poses: Vec<Pose> = (0..60)
        .map(|i| {
            let a = i as f32 / 60.0 * std::f32::consts::TAU;
            let p = c + Vec3::new(0.6 * a.cos(), 0.0, 0.6 * a.sin());
            let p = if sim.free.is_free(p.x, p.z) { p } else { c };
            camera_pose(p, a + if i % 2 == 0 { 0.0 } else { 1.2 })
        })
        .collect();
    let held_out = sim
        .held_out_poses(8, 17, glam::Vec2::new(c.x, c.z), 0.0)
        .into_iter()
        .filter(|p| (p.translation() - c).length() < 2.5)
        .collect::<Vec<_>>();
    let config = MapperConfig {
        capacity: 200_000,
        iterations_per_keyframe: per_kf,
        final_iterations: final_its,
        insert_stride: stride,
        densify_every,
        sh_degree,
        ..MapperConfig::default()
    };
    let mut config = config;
    if let Some(lr) = scale_lr {
        config.learning_rates.log_scales = lr;
    }
    let mut mapper = Mapper::new(config);
    let started = std::time::Instant::now();
    for p in &poses {
        let obs = sim.render_at(p)?;
        mapper.insert_keyframe(
            &obs.rgb,
            with_depth.then_some(obs.depth_m.as_slice()),
            camera_of(p, &k, size, size, 1),
        );
        mapper.iterate(per_kf);
    }
    mapper.iterate(final_its);
    let seconds = started.elapsed().as_secs_f64();
    let mut eval = |poses: &[Pose], name: &str| -> anyhow::Result<(f32, f32)> {
        let (mut psnr, mut ssim) = (0.0, 0.0);
        for (i, p) in poses.iter().enumerate() {
            let truth = sim.render_at(p)?;
            let r = mapper.render(&camera_of(p, &k, size, size, 1));
            let img = rgb_to_u8(&r.colour);
            psnr += psnr_u8(&img, &truth.rgb).min(60.0);
            ssim += ssim_rgb(
                &rgb_from_u8(&img),
                &rgb_from_u8(&truth.rgb),
                size as usize,
                size as usize,
            );
            if i < 6 {
                let mut side = vec![0u8; (size * size * 6) as usize];
                for y in 0..size as usize {
                    let row = size as usize * 3;
                    side[y * row * 2..y * row * 2 + row]
                        .copy_from_slice(&img[y * row..(y + 1) * row]);
                    side[y * row * 2 + row..(y + 1) * row * 2]
                        .copy_from_slice(&truth.rgb[y * row..(y + 1) * row]);
                }
                write_png_rgb(&out.join(format!("{name}_{i}.png")), &side, size * 2, size)?;
            }
        }
        Ok((
            psnr / poses.len().max(1) as f32,
            ssim / poses.len().max(1) as f32,
        ))
    };
    let (tp, ts) = eval(&poses, "train")?;
    let (hp, hs) = eval(&held_out, "held_out")?;
    let line = format!(
        "60 keyframes at {size}² (stride {stride}, densify every {densify_every}, depth {with_depth}, supersample {supersample}), {per_kf} iterations each + {final_its}: {} Gaussians, {:.0} s ({:.1} iterations/s, {}); training views PSNR {tp:.2} dB SSIM {ts:.3}; {} held-out poses PSNR {hp:.2} dB SSIM {hs:.3}",
        mapper.gaussians.len(), seconds, mapper.stats.iterations as f64 / seconds, mapper.backend(), held_out.len()
    );
    println!("{line}");
    std::fs::write(out.join("result.txt"), line + "\n")?;
    Ok(())
}
