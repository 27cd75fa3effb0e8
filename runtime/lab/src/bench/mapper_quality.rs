//! How faithful the map is on what it saw, and how fast it gets there: the dense capture of
//! procedural room 7 (60 views on a 0.6 m circle at 128², looking outward and sideways in
//! turn, depth on, fixed seeds), every 8th view held out of mapping. The rest are mapped in
//! lock-step (`iterations_per_keyframe` after each, `final_iterations` at the end); then:
//! - **training views**: PSNR and SSIM at every mapped keyframe (mean and worst);
//! - **interpolated views**: the held-out capture views, between mapped ones;
//! - **scene views**: seeded free poses ≥ 1 m from the start, scored over *observed* pixels
//!   only (a pixel is observed when its surface point, from the true depth, lies within
//!   the depth of some keyframe that sees it), with the observed fraction beside it;
//! - the wall time, the final Gaussian count and the capacity.

use super::machine;
use crate::eval::fit::masked_psnr;
use crate::eval::observed::observed;
use anyhow::{Context, Result};
use glam::Vec3;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;
use vantage_recon::gaussians::Camera;
use vantage_recon::loss::ssim_rgb;
use vantage_recon::mapper::{rgb_from_u8, rgb_to_u8, CpuPath, Mapper, MapperConfig, SeedShape};
use vantage_recon::metrics::psnr_u8;
use vantage_runtime::keyframes::splat::camera_of;
use vantage_sim_bridge::sim::agent::camera_pose;
use vantage_sim_bridge::sim::{Observation, SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::Pose;

/// What a run maps with: the flags of `vantage bench mapper-quality` (their defaults are the
/// benchmark's), and the capture's fixed shape.
#[derive(Debug, Clone, Copy, Serialize, clap::Args)]
pub struct QualitySettings {
    #[arg(skip = 128u32)]
    pub size: u32,
    #[arg(skip = 60usize)]
    pub views: usize,
    #[arg(long, default_value_t = 20)]
    pub iterations_per_keyframe: u32,
    #[arg(long, default_value_t = 400)]
    pub final_iterations: u32,
    /// Frames rendered N× larger and box-filtered (anti-aliased; 1 = point-sampled).
    #[arg(long, default_value_t = 1)]
    pub supersample: u32,
    #[arg(skip = 16usize)]
    pub scene_views: usize,
    #[arg(skip = 200_000usize)]
    pub capacity: usize,
    /// Map on the CPU reference instead of the footprint path (the speed baseline).
    #[arg(long)]
    pub reference: bool,
    /// Adam steps every Gaussian, seen or not (3DGS), instead of the visible ones.
    #[arg(long)]
    pub adam_all: bool,
    /// Learning rate of the log-scales (default: the mapper's).
    #[arg(long)]
    pub lr_log_scales: Option<f32>,
    /// Learning rate of the colour (SH band 0; default: the mapper's).
    #[arg(long)]
    pub lr_colour: Option<f32>,
    /// Learning rate of the means (default: the mapper's).
    #[arg(long)]
    pub lr_means: Option<f32>,
    /// Seeding: a new Gaussian's σ in pixels of its keyframe (default: the mapper's).
    #[arg(long)]
    pub insert_radius_px: Option<f32>,
    /// Seeding: a new Gaussian's opacity (default: the mapper's).
    #[arg(long)]
    pub insert_opacity: Option<f32>,
    /// Seeding: spheres instead of ellipses flat in the surface ([`SeedShape`]).
    #[arg(long)]
    pub isotropic_seeds: bool,
    /// The final iterations favour the last keyframes, as the mapping phase does, instead
    /// of drawing them uniformly ([`Mapper::refine`]).
    #[arg(long)]
    pub final_recent: bool,
    /// The map's renders are scored at N× the frame's size, box-filtered down: a proxy for
    /// an anti-aliased rasteriser, to tell aliasing of small splats from missing content
    /// (1: as the mapper renders).
    #[arg(long, default_value_t = 1)]
    pub render_supersample: u32,
}

impl Default for QualitySettings {
    /// The flags' defaults.
    fn default() -> Self {
        #[derive(clap::Parser)]
        struct Flags {
            #[command(flatten)]
            settings: QualitySettings,
        }
        <Flags as clap::Parser>::parse_from(["mapper-quality"]).settings
    }
}

impl QualitySettings {
    /// 12 views at 64², 2 + 20 iterations, 4 scene views: a check that the benchmark runs.
    pub fn quick(self) -> Self {
        QualitySettings {
            size: 64,
            views: 12,
            iterations_per_keyframe: 2,
            final_iterations: 20,
            scene_views: 4,
            ..self
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ViewScore {
    pub psnr_db: f32,
    pub ssim: f32,
}

#[derive(Debug, Clone, Serialize)]
pub struct SceneView {
    /// PSNR over the observed pixels only.
    pub masked_psnr_db: f32,
    /// The same for the colours the nearest observing keyframe recorded at each observed
    /// pixel's surface point: the capture's own ceiling for this view, which a keyframe that
    /// saw the surface from farther away (coarser) or at a slant cannot reach.
    pub recorded_psnr_db: f32,
    pub observed_fraction: f32,
}

#[derive(Debug, Clone, Serialize)]
pub struct MapperQuality {
    pub machine: String,
    pub settings: QualitySettings,
    pub backend: String,
    pub keyframes: usize,
    pub iterations: u64,
    pub gaussians: usize,
    pub seconds: f64,
    pub training: Vec<ViewScore>,
    pub training_mean_psnr_db: f32,
    pub training_worst_psnr_db: f32,
    pub training_mean_ssim: f32,
    pub interpolated: Vec<ViewScore>,
    pub interpolated_mean_psnr_db: f32,
    pub scene: Vec<SceneView>,
    pub scene_mean_masked_psnr_db: f32,
    pub scene_mean_recorded_psnr_db: f32,
    pub scene_mean_observed_fraction: f32,
}

/// Map | truth | observed mask side by side (RGB8, `size`² each).
fn write_triptych(path: &Path, map: &[u8], truth: &[u8], mask: &[bool], size: u32) -> Result<()> {
    let n = size as usize;
    let mut out = vec![0u8; n * n * 9];
    for y in 0..n {
        for x in 0..n {
            let (i, o) = (y * n + x, y * 3 * n + x);
            out[o * 3..o * 3 + 3].copy_from_slice(&map[i * 3..i * 3 + 3]);
            out[(o + n) * 3..(o + n) * 3 + 3].copy_from_slice(&truth[i * 3..i * 3 + 3]);
            out[(o + 2 * n) * 3..(o + 2 * n) * 3 + 3].fill(if mask[i] { 255 } else { 0 });
        }
    }
    vantage_runtime::files::write_png_rgb(path, &out, 3 * size, size)?;
    Ok(())
}

/// Runs the capture and scores it; with `images`, each scene view is written there as
/// `scene-NN.png` (map | truth | observed mask).
/// With `save_map`, the final map is written there as a 3DGS `.ply`.
pub fn run(
    s: QualitySettings,
    images: Option<&Path>,
    save_map: Option<&Path>,
) -> Result<MapperQuality> {
    if let Some(dir) = images {
        std::fs::create_dir_all(dir)?;
    }
    let size = s.size;
    let sim = Simulator::new(
        &SceneSource::Procedural(7),
        SimConfig {
            width: size,
            height: size,
            supersample: s.supersample,
            ..SimConfig::default()
        },
        2,
    )?;
    let k = sim.config.intrinsics();
    let c = sim.pose().translation();
    let poses: Vec<Pose> = (0..s.views)
        .map(|i| {
            let a = i as f32 / s.views as f32 * std::f32::consts::TAU;
            let p = c + Vec3::new(0.6 * a.cos(), 0.0, 0.6 * a.sin());
            let p = if sim.free.is_free(p.x, p.z) { p } else { c };
            camera_pose(p, a + if i % 2 == 0 { 0.0 } else { 1.2 })
        })
        .collect();
    let views: Vec<Observation> = poses
        .iter()
        .map(|p| sim.render_at(p))
        .collect::<Result<_, _>>()?;
    let (mapped, interpolated): (Vec<usize>, Vec<usize>) =
        (0..views.len()).partition(|i| i % 8 != 7);
    let config = MapperConfig {
        capacity: s.capacity,
        iterations_per_keyframe: s.iterations_per_keyframe,
        final_iterations: s.final_iterations,
        cpu_path: if s.reference {
            CpuPath::Reference
        } else {
            CpuPath::Footprint
        },
        adam_visible_only: !s.adam_all,
        ..MapperConfig::default()
    };
    let mut config = config;
    let lr = &mut config.learning_rates;
    lr.log_scales = s.lr_log_scales.unwrap_or(lr.log_scales);
    lr.sh_dc = s.lr_colour.unwrap_or(lr.sh_dc);
    lr.means = s.lr_means.unwrap_or(lr.means);
    config.insert_radius_px = s.insert_radius_px.unwrap_or(config.insert_radius_px);
    config.insert_opacity = s.insert_opacity.unwrap_or(config.insert_opacity);
    if s.isotropic_seeds {
        config.seed_shape = SeedShape::Isotropic;
    }
    let mut mapper = Mapper::new(config);
    let camera = |p: &Pose| camera_of(p, &k, size, size, 1);
    let t0 = Instant::now();
    for &i in &mapped {
        let v = &views[i];
        mapper.insert_keyframe(&v.rgb, Some(&v.depth_m), camera(&v.world_from_camera));
        mapper.iterate(s.iterations_per_keyframe);
    }
    if s.final_recent {
        mapper.iterate(s.final_iterations);
    } else {
        mapper.refine(s.final_iterations);
    }
    let seconds = t0.elapsed().as_secs_f64();

    let n = s.render_supersample.max(1);
    let mut score = |v: &Observation| -> (ViewScore, Vec<u8>) {
        let img = rgb_to_u8(&render_filtered(
            &mut mapper,
            &camera(&v.world_from_camera),
            n,
        ));
        let ssim = ssim_rgb(
            &rgb_from_u8(&img),
            &rgb_from_u8(&v.rgb),
            size as usize,
            size as usize,
        );
        (
            ViewScore {
                psnr_db: psnr_u8(&img, &v.rgb).min(60.0),
                ssim,
            },
            img,
        )
    };
    let training: Vec<ViewScore> = mapped.iter().map(|&i| score(&views[i]).0).collect();
    let interpolated: Vec<ViewScore> = interpolated.iter().map(|&i| score(&views[i]).0).collect();
    let keyframes: Vec<Observation> = mapped.iter().map(|&i| views[i].clone()).collect();
    let scene_poses = sim.held_out_poses(s.scene_views, 17, glam::Vec2::new(c.x, c.z), 1.0);
    let mut scene = Vec::new();
    for p in &scene_poses {
        let truth = sim.render_at(p)?;
        let (_, img) = score(&truth);
        let seen = observed(&truth, &keyframes, &k, size, size);
        let mask: Vec<bool> = seen.iter().map(Option::is_some).collect();
        // the keyframes' own colours where they saw the surface: what a map that stored
        // exactly what was captured would show (a ceiling for the scene views' figure)
        let recorded: Vec<u8> = seen.iter().flat_map(|c| c.unwrap_or([0; 3])).collect();
        if let Some(dir) = images {
            let path = dir.join(format!("scene-{:02}.png", scene.len()));
            write_triptych(&path, &img, &truth.rgb, &mask, size)?;
        }
        scene.push(SceneView {
            masked_psnr_db: masked_psnr(&img, &truth.rgb, Some(&mask)).unwrap_or(0.0),
            recorded_psnr_db: masked_psnr(&recorded, &truth.rgb, Some(&mask)).unwrap_or(0.0),
            observed_fraction: mask.iter().filter(|m| **m).count() as f32 / mask.len() as f32,
        });
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len().max(1) as f32;
    let tp: Vec<f32> = training.iter().map(|v| v.psnr_db).collect();
    let observed_scene: Vec<&SceneView> =
        scene.iter().filter(|v| v.observed_fraction > 0.0).collect();
    if let Some(path) = save_map {
        vantage_runtime::files::write_atomic(path, &vantage_recon::ply::write(&mapper.gaussians))
            .with_context(|| format!("writing the map to {}", path.display()))?;
    }
    Ok(MapperQuality {
        machine: machine(),
        settings: s,
        backend: mapper.backend(),
        keyframes: mapped.len(),
        iterations: mapper.stats.iterations,
        gaussians: mapper.gaussians.len(),
        seconds,
        training_mean_psnr_db: mean(&tp),
        training_worst_psnr_db: tp.iter().copied().fold(f32::INFINITY, f32::min),
        training_mean_ssim: mean(&training.iter().map(|v| v.ssim).collect::<Vec<_>>()),
        interpolated_mean_psnr_db: mean(
            &interpolated.iter().map(|v| v.psnr_db).collect::<Vec<_>>(),
        ),
        scene_mean_masked_psnr_db: mean(
            &observed_scene
                .iter()
                .map(|v| v.masked_psnr_db)
                .collect::<Vec<_>>(),
        ),
        scene_mean_recorded_psnr_db: mean(
            &observed_scene
                .iter()
                .map(|v| v.recorded_psnr_db)
                .collect::<Vec<_>>(),
        ),
        scene_mean_observed_fraction: mean(
            &scene
                .iter()
                .map(|v| v.observed_fraction)
                .collect::<Vec<_>>(),
        ),
        training,
        interpolated,
        scene,
    })
}

/// The map's render of `camera` at `n`× its size, each `n × n` block averaged.
fn render_filtered(mapper: &mut Mapper, camera: &Camera, n: u32) -> Vec<Vec3> {
    if n == 1 {
        return mapper.render(camera).colour.clone();
    }
    let f = n as f32;
    let big = Camera {
        fx: camera.fx * f,
        fy: camera.fy * f,
        // pixel centres at integers: x' = (x + 0.5)·n − 0.5
        cx: (camera.cx + 0.5) * f - 0.5,
        cy: (camera.cy + 0.5) * f - 0.5,
        width: camera.width * n,
        height: camera.height * n,
        ..*camera
    };
    let colour = &mapper.render(&big).colour;
    let (w, n) = (camera.width as usize, n as usize);
    (0..(camera.height as usize) * w)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let sum: Vec3 = (0..n * n)
                .map(|j| colour[(y * n + j / n) * w * n + x * n + j % n])
                .sum();
            sum / (n * n) as f32
        })
        .collect()
}

pub fn table(q: &MapperQuality) -> String {
    format!(
        "Mapper quality, {} ({}), procedural:7 dense circle at {}² (supersample {}): {} keyframes, {} + {} iterations ({} in all), {} Gaussians of {}, {:.1} s\n\
         training views      PSNR {:.2} dB (worst {:.2})  SSIM {:.3}\n\
         interpolated views  PSNR {:.2} dB ({} views)\n\
         scene views         PSNR over observed pixels {:.2} dB (the keyframes' own colours there: {:.2} dB), observed {:.0} % ({} views)\n",
        q.machine,
        q.backend,
        q.settings.size,
        q.settings.supersample,
        q.keyframes,
        q.settings.iterations_per_keyframe,
        q.settings.final_iterations,
        q.iterations,
        q.gaussians,
        q.settings.capacity,
        q.seconds,
        q.training_mean_psnr_db,
        q.training_worst_psnr_db,
        q.training_mean_ssim,
        q.interpolated_mean_psnr_db,
        q.interpolated.len(),
        q.scene_mean_masked_psnr_db,
        q.scene_mean_recorded_psnr_db,
        100.0 * q.scene_mean_observed_fraction,
        q.scene.len()
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Quat;
    use vantage_recon::gaussians::Splat;

    /// A splat many pixels wide renders nearly the same filtered; one far smaller than a
    /// pixel is spread over its pixel's neighbourhood, and its colour is kept on average.
    #[test]
    fn a_filtered_render_keeps_wide_splats_and_spreads_sub_pixel_ones() {
        let (w, h) = (16, 16);
        let camera = Camera::look_at(Vec3::ZERO, Vec3::Z, w, h, std::f32::consts::FRAC_PI_2);
        let map = |scale: f32| {
            let mut m = Mapper::new(MapperConfig::default());
            assert!(m.gaussians.push(Splat {
                mean: Vec3::new(0.0, 0.0, 2.0),
                scale: Vec3::splat(scale),
                rotation: Quat::IDENTITY,
                opacity: 0.9,
                colour: Vec3::splat(0.8),
            }));
            m
        };
        let diff = |a: &[Vec3], b: &[Vec3]| {
            a.iter()
                .zip(b)
                .map(|(p, q)| (*p - *q).abs().max_element())
                .fold(0.0f32, f32::max)
        };
        let total = |img: &[Vec3]| img.iter().map(|c| c.x).sum::<f32>();
        // σ 4 px at fx 8 and 2 m
        let mut wide = map(1.0);
        let plain = render_filtered(&mut wide, &camera, 1);
        let filtered = render_filtered(&mut wide, &camera, 4);
        assert!(total(&plain) > 10.0);
        assert!(
            diff(&plain, &filtered) < 0.02,
            "{}",
            diff(&plain, &filtered)
        );
        // σ 0.04 px: only the dilation makes it visible unfiltered
        let mut small = map(0.01);
        let plain = render_filtered(&mut small, &camera, 1);
        let filtered = render_filtered(&mut small, &camera, 4);
        assert!(diff(&plain, &filtered) > 0.1, "{}", diff(&plain, &filtered));
        assert!(total(&filtered) > 0.0);
    }
}
