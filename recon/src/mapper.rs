//! The incremental mapper: keyframes in, Gaussians added where the map does not explain the
//! view, a bounded window of keyframes optimised, renders out. Runs on the CPU reference
//! pipeline (`crate::cpu`); the GPU kernels slot in behind the same calls.
//!
//! Two schedules over the same code: lock-step ([`Mapper::iterate`] exactly N times per
//! keyframe and M at the end, the same budget for every agent whatever the machine's load) and
//! continuous ([`Mapper::optimise_for`] a wall-clock budget between keyframes, for deploy).

use crate::adam::{Adam, LearningRates};
use crate::cpu::{
    backward, bin_tiles, project, rasterize, Cutoffs, PixelGrads, Projected, Rendered, Tiles,
};
use crate::gaussians::{Camera, Gaussians, Grads, Splat};
use crate::gpu::GpuSplatter;
use crate::loss::{loss, LossConfig, LossValue};
use glam::{Quat, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapperConfig {
    /// Gaussians the map may hold.
    pub capacity: usize,
    /// Lock-step: iterations after each keyframe.
    pub iterations_per_keyframe: u32,
    /// Lock-step: iterations at the end of an episode.
    pub final_iterations: u32,
    /// Half of the iterations use the last `window` keyframes, half any earlier one.
    pub window: usize,
    /// Keyframes kept for optimisation; beyond this an older one (outside the recent window)
    /// is forgotten at random, so a long deploy run holds bounded memory and a spread of
    /// old views.
    pub max_keyframes: usize,
    pub learning_rates: LearningRates,
    pub loss: LossConfig,
    /// Every n-th pixel (in x and y) may seed a Gaussian.
    pub insert_stride: u32,
    /// Pixels whose accumulated alpha is below this are unexplained.
    pub insert_alpha: f32,
    /// … as are pixels whose observed depth is below this fraction of the rendered depth.
    pub insert_depth_ratio: f32,
    /// Seeds' standard deviation in pixels of the keyframe, per stride step.
    pub insert_radius_px: f32,
    pub insert_opacity: f32,
    /// Gaussians with opacity below this are pruned (their slots reused).
    pub prune_opacity: f32,
    pub prune_every: u32,
    pub background: Vec3,
    pub seed: u64,
}

impl Default for MapperConfig {
    fn default() -> Self {
        MapperConfig {
            capacity: 20_000,
            iterations_per_keyframe: 30,
            final_iterations: 100,
            window: 8,
            max_keyframes: 64,
            learning_rates: LearningRates::default(),
            loss: LossConfig::default(),
            insert_stride: 1,
            insert_alpha: 0.5,
            insert_depth_ratio: 0.8,
            insert_radius_px: 0.5,
            insert_opacity: 0.9,
            prune_opacity: 0.005,
            prune_every: 50,
            background: Vec3::ZERO,
            seed: 0,
        }
    }
}

/// A keyframe as the mapper keeps it (linear RGB in [0, 1], depth in metres, 0 = none).
#[derive(Debug, Clone)]
pub struct Keyframe {
    pub camera: Camera,
    pub rgb: Vec<Vec3>,
    pub depth: Option<Vec<f32>>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MapperStats {
    pub keyframes: u64,
    pub iterations: u64,
    pub inserted: u64,
    pub pruned: u64,
    /// Gaussians removed because a step made them NaN or infinite.
    pub diverged: u64,
    /// Insertions refused because the map was full.
    pub full: u64,
    /// Keyframes dropped from the optimisation set (`max_keyframes`).
    pub forgotten: u64,
}

pub struct Mapper {
    pub config: MapperConfig,
    pub gaussians: Gaussians,
    adam: Adam,
    pub keyframes: Vec<Keyframe>,
    rng: ChaCha8Rng,
    pub stats: MapperStats,
    pub last_loss: LossValue,
    cutoffs: Cutoffs,
    splats: Vec<Projected>,
    tiles: Tiles,
    rendered: Rendered,
    pixel_grads: PixelGrads,
    grads: Grads,
    /// When set, render and backward run on the GPU kernels instead of the CPU reference.
    gpu: Option<GpuSplatter>,
}

/// A GPU failure falls back to the CPU reference; said once on stderr (the library has no
/// logger of its own).
fn report_gpu_fallback(reason: &str) {
    eprintln!("vantage-recon: GPU splatting failed ({reason}); continuing on the CPU reference");
}

/// RGB8 to linear [0, 1] floats.
pub fn rgb_from_u8(rgb: &[u8]) -> Vec<Vec3> {
    rgb.chunks_exact(3)
        .map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32) / 255.0)
        .collect()
}

/// Linear [0, 1] floats to RGB8.
pub fn rgb_to_u8(rgb: &[Vec3]) -> Vec<u8> {
    rgb.iter()
        .flat_map(|c| {
            let c = (c.clamp(Vec3::ZERO, Vec3::ONE) * 255.0).round();
            [c.x as u8, c.y as u8, c.z as u8]
        })
        .collect()
}

impl Mapper {
    pub fn new(config: MapperConfig) -> Self {
        Mapper {
            gaussians: Gaussians::with_capacity(config.capacity),
            adam: Adam::new(config.learning_rates),
            keyframes: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            stats: MapperStats::default(),
            last_loss: LossValue::default(),
            cutoffs: Cutoffs::default(),
            splats: Vec::new(),
            tiles: Tiles::default(),
            rendered: Rendered::default(),
            pixel_grads: PixelGrads::default(),
            grads: Grads::default(),
            gpu: None,
            config,
        }
    }

    /// The same mapper with render and backward on the GPU (`splatter` sized for
    /// `config.capacity` and the keyframes' size).
    pub fn with_gpu(config: MapperConfig, splatter: GpuSplatter) -> Self {
        let mut m = Mapper::new(config);
        m.gpu = Some(splatter);
        m
    }

    /// Bytes of the GPU buffers (0 on the CPU reference).
    pub fn gpu_buffer_bytes(&self) -> u64 {
        self.gpu.as_ref().map_or(0, |g| g.buffer_bytes())
    }

    /// Bytes of the parameters and Adam's two moments at capacity (14 floats each).
    pub fn parameter_bytes(&self) -> u64 {
        (self.gaussians.capacity * 14 * 4 * 3) as u64
    }

    /// "cpu" or the GPU adapter's name.
    pub fn backend(&self) -> String {
        self.gpu
            .as_ref()
            .map_or("cpu reference".into(), |g| g.adapter.clone())
    }

    fn forward(&mut self, camera: &Camera) {
        if let Some(gpu) = self.gpu.as_mut() {
            match gpu.render(
                &self.gaussians,
                camera,
                &self.cutoffs,
                self.config.background,
                &mut self.rendered,
            ) {
                Ok(()) => return,
                Err(e) => {
                    report_gpu_fallback(&e.to_string());
                    self.gpu = None;
                }
            }
        }
        project(&self.gaussians, camera, &self.cutoffs, &mut self.splats);
        bin_tiles(&self.splats, camera.width, camera.height, &mut self.tiles);
        rasterize(
            &self.splats,
            &self.tiles,
            camera.width,
            camera.height,
            self.config.background,
            &self.cutoffs,
            &mut self.rendered,
        );
    }

    /// Renders the map from `camera` (colour, depth, alpha).
    pub fn render(&mut self, camera: &Camera) -> &Rendered {
        self.forward(camera);
        &self.rendered
    }

    /// Adds a keyframe and seeds Gaussians where the map does not explain it: accumulated
    /// alpha below `insert_alpha`, or observed depth well in front of the rendered depth.
    /// With depth, a seed sits on the back-projected pixel with radius depth/focal·stride and
    /// the pixel's colour; without, at a random depth in 1–5 m (a coarse start). Returns how
    /// many were added.
    pub fn insert_keyframe(
        &mut self,
        rgb: &[u8],
        depth_m: Option<&[f32]>,
        camera: Camera,
    ) -> usize {
        let (w, h) = (camera.width, camera.height);
        let rgb = rgb_from_u8(rgb);
        let depth = depth_m.map(|d| d.to_vec());
        self.render(&camera);
        let stride = self.config.insert_stride.max(1);
        let mut added = 0;
        for y in (stride / 2..h).step_by(stride as usize) {
            for x in (stride / 2..w).step_by(stride as usize) {
                let i = (y * w + x) as usize;
                let alpha = self.rendered.alpha[i];
                let observed = depth.as_ref().map(|d| d[i]).filter(|d| *d > 0.0);
                let rendered_depth = if alpha > 1e-3 {
                    self.rendered.depth[i] / alpha
                } else {
                    f32::INFINITY
                };
                let unexplained = alpha < self.config.insert_alpha
                    || observed
                        .is_some_and(|d| d < self.config.insert_depth_ratio * rendered_depth);
                if !unexplained {
                    continue;
                }
                if depth.is_some() && observed.is_none() {
                    continue; // no depth at this pixel: nothing to seed from
                }
                let z = observed.unwrap_or_else(|| self.rng.random_range(1.0..5.0));
                let ray = Vec3::new(
                    (x as f32 - camera.cx) / camera.fx,
                    (y as f32 - camera.cy) / camera.fy,
                    1.0,
                );
                let mean = camera.centre + camera.rotation * (ray * z);
                let radius = z / camera.fx * stride as f32 * self.config.insert_radius_px;
                let ok = self.gaussians.push(Splat {
                    mean,
                    scale: Vec3::splat(radius),
                    rotation: Quat::IDENTITY,
                    opacity: self.config.insert_opacity,
                    colour: rgb[i],
                });
                if !ok {
                    self.stats.full += 1;
                    break;
                }
                added += 1;
            }
        }
        self.stats.inserted += added as u64;
        self.stats.keyframes += 1;
        self.keyframes.push(Keyframe { camera, rgb, depth });
        self.forget_old_keyframes();
        added
    }

    /// Drops random keyframes older than the recent window while more than `max_keyframes`
    /// are held.
    fn forget_old_keyframes(&mut self) {
        let keep = self.config.max_keyframes.max(self.config.window).max(1);
        while self.keyframes.len() > keep {
            let older = self.keyframes.len() - self.config.window.min(self.keyframes.len() - 1);
            let i = self.rng.random_range(0..older);
            self.keyframes.remove(i);
            self.stats.forgotten += 1;
        }
    }

    fn pick_keyframe(&mut self) -> usize {
        let n = self.keyframes.len();
        let recent = n.saturating_sub(self.config.window);
        if recent == 0 || self.rng.random_bool(0.5) {
            self.rng.random_range(recent..n)
        } else {
            self.rng.random_range(0..recent)
        }
    }

    /// One optimisation step on one keyframe of the window; returns its loss.
    pub fn step(&mut self) -> Option<LossValue> {
        if self.keyframes.is_empty() || self.gaussians.is_empty() {
            return None;
        }
        let k = self.pick_keyframe();
        let camera = self.keyframes[k].camera;
        self.forward(&camera);
        let kf = &self.keyframes[k];
        let value = loss(
            &self.rendered,
            &kf.rgb,
            kf.depth.as_deref(),
            &self.config.loss,
            &mut self.pixel_grads,
        );
        let on_gpu = match self.gpu.as_mut() {
            Some(gpu) => gpu.backward(&self.pixel_grads, &mut self.grads).is_ok(),
            None => false,
        };
        if !on_gpu {
            if self.gpu.is_some() {
                // the GPU failed mid-step: finish on the CPU from a fresh forward pass
                self.gpu = None;
                self.forward(&camera);
            }
            self.grads.clear(self.gaussians.len());
            backward(
                &self.gaussians,
                &camera,
                &self.splats,
                &self.tiles,
                &self.rendered,
                self.config.background,
                &self.cutoffs,
                &self.pixel_grads,
                &mut self.grads,
            );
        }
        self.adam.step(&mut self.gaussians, &self.grads);
        self.guard();
        self.stats.iterations += 1;
        if self
            .stats
            .iterations
            .is_multiple_of(self.config.prune_every.max(1) as u64)
        {
            self.prune();
        }
        self.last_loss = value;
        Some(value)
    }

    /// Exactly `n` steps (lock-step schedule).
    pub fn iterate(&mut self, n: u32) {
        for _ in 0..n {
            if self.step().is_none() {
                break;
            }
        }
    }

    /// Steps until `budget` has passed (continuous schedule, between keyframes).
    pub fn optimise_for(&mut self, budget: std::time::Duration) -> u32 {
        let end = std::time::Instant::now() + budget;
        let mut n = 0;
        while std::time::Instant::now() < end && self.step().is_some() {
            n += 1;
        }
        n
    }

    /// Removes Gaussians a step made non-finite (never propagated to a render).
    fn guard(&mut self) {
        let keep: Vec<bool> = (0..self.gaussians.len())
            .map(|i| self.gaussians.is_finite(i))
            .collect();
        self.stats.diverged += self.remove_unkept(&keep);
    }

    /// Removes nearly transparent Gaussians; their slots take new ones.
    pub fn prune(&mut self) {
        let keep: Vec<bool> = (0..self.gaussians.len())
            .map(|i| self.gaussians.opacity(i) >= self.config.prune_opacity)
            .collect();
        self.stats.pruned += self.remove_unkept(&keep);
    }

    /// Drops the Gaussians (and their Adam moments) not kept; returns how many.
    fn remove_unkept(&mut self, keep: &[bool]) -> u64 {
        let removed = keep.iter().filter(|k| !**k).count();
        if removed > 0 {
            self.gaussians.retain(keep);
            self.adam.retain(keep);
        }
        removed as u64
    }

    /// Lets a test or a fault injector corrupt a parameter (the divergence guard's test).
    pub fn gaussians_mut(&mut self) -> &mut Gaussians {
        &mut self.gaussians
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_at_most_max_keyframes_and_always_the_recent_window() {
        let mut m = Mapper::new(MapperConfig {
            max_keyframes: 4,
            window: 2,
            capacity: 10_000,
            ..MapperConfig::default()
        });
        let (w, h) = (8, 8);
        for k in 0..10 {
            let eye = Vec3::new(k as f32, 0.0, 0.0);
            let camera = Camera::look_at(eye, eye + Vec3::Z, w, h, std::f32::consts::FRAC_PI_2);
            m.insert_keyframe(&vec![100; (w * h * 3) as usize], None, camera);
            assert!(m.keyframes.len() <= 4);
        }
        assert_eq!(m.keyframes.len(), 4);
        assert_eq!(m.stats.forgotten, 6);
        assert_eq!(m.stats.keyframes, 10);
        let last: Vec<f32> = m.keyframes[2..].iter().map(|k| k.camera.centre.x).collect();
        assert_eq!(last, vec![8.0, 9.0], "the recent window is never forgotten");
    }
}
