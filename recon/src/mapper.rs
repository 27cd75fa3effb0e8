//! The incremental mapper: keyframes in, Gaussians added where the map does not explain the
//! view, a bounded window of keyframes optimised, renders out. Runs on the CPU reference
//! pipeline (`crate::cpu`) or on the GPU kernels behind the same calls (render, backward and
//! Adam on the GPU; the map's CPU copy is read back after each step for insertion, pruning
//! and the divergence guard).
//!
//! Two schedules over the same code: lock-step ([`Mapper::iterate`] exactly N times per
//! keyframe and M at the end, the same budget for every agent whatever the machine's load) and
//! continuous ([`Mapper::optimise_for`] a wall-clock budget between keyframes, for deploy).

use crate::adam::{Adam, LearningRates};
use crate::cpu::footprint;
use crate::cpu::Threads;
use crate::cpu::{
    backward, bin_tiles, project, rasterize, Cutoffs, Pass, PixelGrads, Projected, Rendered, Tiles,
};
use crate::gaussians::{Camera, Gaussians, Grads, Splat};
use crate::gpu::GpuSplatter;
use crate::loss::{loss_with, LossConfig, LossScratch, LossValue};
use crate::sh::ShDegree;
use glam::{Mat3, Quat, Vec3};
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
    /// The rates of a step on a keyframe without depth: its seeds started at random depths
    /// and only colour can move them, metres at a time.
    pub learning_rates_without_depth: LearningRates,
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
    /// The shape of a seed where the depth gives the surface's normal.
    pub seed_shape: SeedShape,
    /// Gaussians with opacity below this are pruned (their slots reused).
    pub prune_opacity: f32,
    pub prune_every: u32,
    /// Every n steps (0 = never), Gaussians whose mean screen-space positional gradient
    /// (|∂L/∂mean| · depth / focal, per pixel moved) exceeds `densify_grad_px` are cloned,
    /// or split in two smaller ones when wider than `split_px` (σ in pixels), at most
    /// `densify_fraction` of the map per round and only into free capacity.
    pub densify_every: u32,
    pub densify_grad_px: f32,
    pub densify_fraction: f32,
    pub split_px: f32,
    pub background: Vec3,
    /// Highest SH band of the map's colour: 0 (view-independent, the cheapest) to 3 (what
    /// 3DGS trains; 48 floats of colour per Gaussian instead of 3).
    pub sh_degree: ShDegree,
    pub seed: u64,
    /// Which CPU pipeline renders and differentiates when there is no GPU.
    pub cpu_path: CpuPath,
    /// Adam steps only the Gaussians the step's view projected (gsplat's `visible_adam`);
    /// false steps them all, as 3DGS's Adam does (CPU path; the GPU kernel steps all).
    pub adam_visible_only: bool,
    /// Threads the CPU fast path (and the loss) share their tiles among: every core by
    /// default; a mapper beside a control loop leaves it a core. The map does not depend
    /// on it.
    pub threads: Threads,
}

/// How a seed is shaped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SeedShape {
    /// A sphere of σ = `insert_radius_px` pixels at its depth.
    Isotropic,
    /// A flat ellipse in the surface (normal from the depth's neighbours): σ as above across
    /// the ray, stretched by 1/cos θ (at most 8×) along it where the surface is seen at an
    /// angle θ, and a tenth of it along the normal — the pixel's footprint on the surface, so
    /// a floor seen at a grazing angle is not seeded as rows of dots that a steeper view sees
    /// as stripes. Isotropic where the normal is unknown (depth edges, the border).
    #[default]
    Surface,
}

/// The CPU pipelines: the same images (to the bit) and gradients (to rounding).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CpuPath {
    /// Each pixel walks its tile's whole list ([`crate::cpu::rasterize`]): the oracle.
    Reference,
    /// Each splat walks its footprint in the tile ([`crate::cpu::footprint`]).
    #[default]
    Footprint,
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
            learning_rates_without_depth: LearningRates::without_depth(),
            loss: LossConfig::default(),
            insert_stride: 1,
            insert_alpha: 0.5,
            insert_depth_ratio: 0.8,
            insert_radius_px: 0.5,
            insert_opacity: 0.9,
            seed_shape: SeedShape::default(),
            prune_opacity: 0.005,
            prune_every: 50,
            // off by default: at the lock-step budgets measured (300 iterations over 8
            // keyframes) cloning and splitting cost 0.4–0.6 dB (recon/README.md)
            densify_every: 0,
            densify_grad_px: 2e-4,
            densify_fraction: 0.05,
            split_px: 1.5,
            background: Vec3::ZERO,
            sh_degree: ShDegree::ZERO,
            seed: 0,
            cpu_path: CpuPath::default(),
            adam_visible_only: true,
            threads: Threads::default(),
        }
    }
}

/// Scale and world rotation of a [`SeedShape::Surface`] seed: axes (along the ray's trace on
/// the surface, across it, the normal), from the camera-space ray and normal.
fn surface_seed(ray: Vec3, normal: Vec3, radius: f32, cam: &Camera) -> (Vec3, Quat) {
    let d = ray.normalize();
    let cos = normal.dot(d).abs().max(1.0 / 8.0);
    let along = (d - normal * normal.dot(d))
        .try_normalize()
        .unwrap_or_else(|| normal.any_orthonormal_vector());
    let across = normal.cross(along);
    let world = cam.rotation * Mat3::from_cols(along, across, normal);
    (
        Vec3::new(radius / cos, radius, 0.1 * radius),
        Quat::from_mat3(&world).normalize(),
    )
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
    /// Gaussians added by densification: cloned, and split (each split adds one).
    pub cloned: u64,
    pub split: u64,
    /// Weakest Gaussians moved out of a full map to make room for a new view's seeds.
    pub relocated: u64,
    /// Splat–pixel pairs the footprint rasterizer evaluated, and those that blended.
    pub pairs_evaluated: u64,
    pub pairs_blended: u64,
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
    footprint: footprint::Pipeline,
    loss_scratch: LossScratch,
    /// The Gaussians the last CPU step's view projected (Adam steps only those).
    visible: Vec<bool>,
    /// Per Gaussian since the last densification: summed screen-space positional gradient,
    /// summed footprint (σ in pixels), and the steps it was seen in.
    densify_grad: Vec<f32>,
    densify_px: Vec<f32>,
    densify_seen: Vec<u32>,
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
            gaussians: Gaussians::with_sh_degree(config.capacity, config.sh_degree),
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
            footprint: footprint::Pipeline::new(config.threads),
            loss_scratch: LossScratch::new(config.threads),
            visible: Vec::new(),
            densify_grad: Vec::new(),
            densify_px: Vec::new(),
            densify_seen: Vec::new(),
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

    /// Bytes of the parameters and Adam's two moments at capacity (14 floats each, plus 3
    /// per SH coefficient beyond band 0).
    pub fn parameter_bytes(&self) -> u64 {
        (self.gaussians.capacity * self.gaussians.parameters_per_gaussian() * 4 * 3) as u64
    }

    /// "cpu footprint", "cpu reference" or the GPU adapter's name.
    pub fn backend(&self) -> String {
        let cpu = match self.config.cpu_path {
            CpuPath::Reference => "cpu reference",
            CpuPath::Footprint => "cpu footprint",
        };
        self.gpu.as_ref().map_or(cpu.into(), |g| g.adapter.clone())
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
        let (w, h) = (camera.width, camera.height);
        let bg = self.config.background;
        let pass = Pass::new(&self.splats, &self.tiles, bg, &self.cutoffs);
        match self.config.cpu_path {
            CpuPath::Reference => rasterize(pass, w, h, &mut self.rendered),
            CpuPath::Footprint => {
                let counts = self.footprint.rasterize(pass, w, h, &mut self.rendered);
                self.stats.pairs_evaluated += counts.evaluated;
                self.stats.pairs_blended += counts.blended;
            }
        }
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
        let mut seeds = Vec::new();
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
                let radius = z / camera.fx * stride as f32 * self.config.insert_radius_px;
                let normal = match (self.config.seed_shape, depth.as_deref()) {
                    (SeedShape::Surface, Some(d)) => camera.surface_normal(d, x, y),
                    _ => None,
                };
                let (scale, rotation) = match normal {
                    Some(n) => surface_seed(ray, n, radius, &camera),
                    None => (Vec3::splat(radius), Quat::IDENTITY),
                };
                seeds.push(Splat {
                    mean: camera.centre + camera.rotation * (ray * z),
                    scale,
                    rotation,
                    opacity: self.config.insert_opacity,
                    colour: rgb[i],
                });
            }
        }
        self.make_room(seeds.len());
        let mut added = 0;
        for seed in seeds {
            if !self.gaussians.push(seed) {
                self.stats.full += 1;
                break;
            }
            added += 1;
        }
        self.stats.inserted += added as u64;
        self.stats.keyframes += 1;
        self.keyframes.push(Keyframe { camera, rgb, depth });
        self.forget_old_keyframes();
        added
    }

    /// Relocation for a full map: removes the least opaque Gaussians (at most a quarter of the
    /// map) so that `wanted` new seeds fit, so a long run keeps mapping new places.
    fn make_room(&mut self, wanted: usize) {
        let n = self.gaussians.len();
        let free = self.gaussians.capacity.saturating_sub(n);
        if wanted <= free || n == 0 {
            return;
        }
        let evict = (wanted - free).min(n / 4);
        if evict == 0 {
            return;
        }
        let mut order: Vec<(f32, usize)> = (0..n)
            .map(|i| (self.gaussians.opacity_logits[i], i))
            .collect();
        order.select_nth_unstable_by(evict - 1, |a, b| a.0.total_cmp(&b.0));
        let mut keep = vec![true; n];
        for &(_, i) in &order[..evict] {
            keep[i] = false;
        }
        self.stats.relocated += self.remove_unkept(&keep);
    }

    /// Adds this step's screen-space positional gradients to the densification statistics.
    fn accumulate_densify_stats(&mut self, camera: &Camera) {
        let n = self.gaussians.len();
        self.densify_grad.resize(n, 0.0);
        self.densify_px.resize(n, 0.0);
        self.densify_seen.resize(n, 0);
        for i in 0..n.min(self.grads.means.len()) {
            let g = self.grads.means[i].length();
            if g == 0.0 {
                continue;
            }
            let z = camera
                .camera_from_world(self.gaussians.means[i])
                .z
                .max(1e-3);
            let sigma = self.gaussians.log_scales[i].max_element().exp();
            self.densify_grad[i] += g * z / camera.fx;
            self.densify_px[i] += sigma * camera.fx / z;
            self.densify_seen[i] += 1;
        }
    }

    /// Clones (small) or splits (wide) the Gaussians the loss pulls hardest on; see
    /// [`MapperConfig::densify_every`]. Returns how many were added.
    pub fn densify(&mut self) -> usize {
        let n = self.gaussians.len().min(self.densify_seen.len());
        let free = self.gaussians.capacity.saturating_sub(self.gaussians.len());
        let budget = ((n as f32 * self.config.densify_fraction) as usize).min(free);
        let mut candidates: Vec<(f32, usize)> = (0..n)
            .filter(|&i| self.densify_seen[i] > 0)
            .map(|i| (self.densify_grad[i] / self.densify_seen[i] as f32, i))
            .filter(|(g, _)| *g > self.config.densify_grad_px)
            .collect();
        candidates.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut added = 0;
        for &(_, i) in candidates.iter().take(budget) {
            let wide = self.densify_px[i] / self.densify_seen[i] as f32 > self.config.split_px;
            let Some(j) = self.gaussians.duplicate(i) else {
                break;
            };
            // the pair keeps the original's opacity where they overlap (1 − (1 − o')² = o, as
            // MCMC-style relocation does); a split's halves are sampled from the original's
            // distribution and shrunk, a clone sits on the original
            let o = self.gaussians.opacity(i);
            let shared = crate::gaussians::logit(1.0 - (1.0 - o).max(0.0).sqrt());
            let scales = self.gaussians.log_scales[i].exp();
            let rotation = crate::gaussians::rotation_matrix(self.gaussians.rotations[i]);
            for k in [i, j] {
                self.gaussians.opacity_logits[k] = shared;
                if wide {
                    let offset = Vec3::new(
                        self.rng.random_range(-1.0..1.0),
                        self.rng.random_range(-1.0..1.0),
                        self.rng.random_range(-1.0..1.0),
                    ) * scales;
                    self.gaussians.means[k] += rotation * offset;
                    self.gaussians.log_scales[k] -= Vec3::splat(1.6f32.ln());
                }
            }
            if wide {
                self.stats.split += 1;
            } else {
                self.stats.cloned += 1;
            }
            added += 1;
        }
        self.densify_grad.iter_mut().for_each(|v| *v = 0.0);
        self.densify_px.iter_mut().for_each(|v| *v = 0.0);
        self.densify_seen.iter_mut().for_each(|v| *v = 0);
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

    /// A keyframe to step on: uniformly from all (`uniform`), else half the time from the
    /// recent window and half from the older ones.
    fn pick_keyframe(&mut self, uniform: bool) -> usize {
        let n = self.keyframes.len();
        if uniform {
            return self.rng.random_range(0..n);
        }
        let recent = n.saturating_sub(self.config.window);
        if recent == 0 || self.rng.random_bool(0.5) {
            self.rng.random_range(recent..n)
        } else {
            self.rng.random_range(0..recent)
        }
    }

    /// One optimisation step on one keyframe of the window; returns its loss.
    pub fn step(&mut self) -> Option<LossValue> {
        self.step_on(false)
    }

    /// [`Mapper::step`] on a keyframe drawn as [`Mapper::pick_keyframe`] does.
    fn step_on(&mut self, uniform: bool) -> Option<LossValue> {
        if self.keyframes.is_empty() || self.gaussians.is_empty() {
            return None;
        }
        let k = self.pick_keyframe(uniform);
        let camera = self.keyframes[k].camera;
        self.forward(&camera);
        let kf = &self.keyframes[k];
        self.adam.lr = if kf.depth.is_some() {
            self.config.learning_rates
        } else {
            self.config.learning_rates_without_depth
        };
        let value = loss_with(
            &self.rendered,
            &kf.rgb,
            kf.depth.as_deref(),
            &self.config.loss,
            &mut self.loss_scratch,
            &mut self.pixel_grads,
        );
        // on the GPU: backward and Adam there (moments resident), parameters read back
        let densify = self.config.densify_every > 0;
        let on_gpu = match self.gpu.as_mut() {
            Some(gpu) => gpu
                .backward_adam(
                    &self.pixel_grads,
                    &mut self.adam,
                    &mut self.gaussians,
                    densify.then_some(&mut self.grads),
                )
                .is_ok(),
            None => false,
        };
        if !on_gpu {
            if self.gpu.is_some() {
                // the GPU failed mid-step: finish on the CPU from a fresh forward pass (Adam's
                // moments restart from zero there)
                report_gpu_fallback("backward or Adam step");
                self.gpu = None;
                self.forward(&camera);
            }
            self.grads
                .clear_for(self.gaussians.len(), self.gaussians.sh_degree);
            let (g, r, dl) = (&self.gaussians, &self.rendered, &self.pixel_grads);
            let bg = self.config.background;
            let pass = Pass::new(&self.splats, &self.tiles, bg, &self.cutoffs);
            match self.config.cpu_path {
                CpuPath::Reference => backward(g, &camera, pass, r, dl, &mut self.grads),
                CpuPath::Footprint => {
                    self.footprint
                        .backward(g, &camera, pass, r, dl, &mut self.grads)
                }
            }
        }
        if densify {
            self.accumulate_densify_stats(&camera);
        }
        if !on_gpu {
            // only what this view saw steps (the projected splats are exactly those)
            self.visible.clear();
            self.visible.resize(self.gaussians.len(), false);
            for s in &self.splats {
                self.visible[s.index as usize] = true;
            }
            let only = self
                .config
                .adam_visible_only
                .then_some(self.visible.as_slice());
            self.adam.step_where(&mut self.gaussians, &self.grads, only);
        }
        self.guard();
        self.stats.iterations += 1;
        let every = self.config.densify_every as u64;
        if every > 0 && self.stats.iterations.is_multiple_of(every) {
            self.densify();
        }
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
        self.steps_on(n, false);
    }

    /// `n` steps with the keyframe drawn uniformly from all kept ones — a final refinement
    /// (as MonoGS ends), where [`Mapper::iterate`] favours the recent window.
    pub fn refine(&mut self, n: u32) {
        self.steps_on(n, true);
    }

    fn steps_on(&mut self, n: u32, uniform: bool) {
        for _ in 0..n {
            if self.step_on(uniform).is_none() {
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
            if let Some(gpu) = self.gpu.as_mut() {
                if let Err(e) = gpu.retain_moments(keep) {
                    report_gpu_fallback(&e.to_string());
                    self.gpu = None;
                }
            }
            // the statistics cover every Gaussian before they follow `keep`
            for v in [&mut self.densify_grad, &mut self.densify_px] {
                v.resize(keep.len(), 0.0);
                crate::gaussians::retain_by(v, keep);
            }
            self.densify_seen.resize(keep.len(), 0);
            crate::gaussians::retain_by(&mut self.densify_seen, keep);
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

    /// A 32² keyframe of a plane tilted 45° about x (normal (0, −1, −1)/√2, depth 2/(1 + ry)),
    /// seeded with `shape`; the Gaussian seeded at pixel (16, 8).
    fn seed_on_a_tilted_plane(shape: SeedShape) -> (Vec3, Mat3) {
        let (w, h) = (32u32, 32u32);
        let camera = Camera {
            rotation: Mat3::IDENTITY,
            centre: Vec3::ZERO,
            fx: 32.0,
            fy: 32.0,
            cx: 15.5,
            cy: 15.5,
            width: w,
            height: h,
        };
        let depth: Vec<f32> = (0..w * h)
            .map(|i| 2.0 / (1.0 + ((i / w) as f32 - 15.5) / 32.0))
            .collect();
        let mut m = Mapper::new(MapperConfig {
            seed_shape: shape,
            ..MapperConfig::default()
        });
        m.insert_keyframe(&vec![128; (w * h * 3) as usize], Some(&depth), camera);
        let g = (8 * w + 16) as usize;
        let q = Quat::from_array(m.gaussians.rotations[g]);
        (m.gaussians.log_scales[g].exp(), Mat3::from_quat(q))
    }

    #[test]
    fn surface_seeds_lie_flat_in_the_surface_and_span_the_pixels_footprint() {
        let (scale, rotation) = seed_on_a_tilted_plane(SeedShape::Surface);
        let normal = Vec3::new(0.0, -1.0, -1.0).normalize();
        assert!(
            rotation.col(2).dot(normal).abs() > 0.999,
            "the thin axis is the normal: {:?}",
            rotation.col(2)
        );
        assert!(scale.z < 0.2 * scale.y, "flat: {scale:?}");
        // the ray at (16, 8) meets the plane at cos θ = |n·d| ≈ 0.55: stretched along it
        let d = Vec3::new(0.5 / 32.0, -7.5 / 32.0, 1.0).normalize();
        let stretch = scale.x / scale.y;
        assert!(
            (stretch - 1.0 / normal.dot(d).abs()).abs() < 0.05,
            "stretch {stretch}"
        );
        let (iso, _) = seed_on_a_tilted_plane(SeedShape::Isotropic);
        assert_eq!(iso.x, iso.z, "isotropic seeds stay spheres");
        assert!((iso.y - scale.y).abs() < 1e-6, "the same σ across the ray");
    }

    /// Ten flat 8×8 keyframes, one metre apart along x; `after` runs after each insertion.
    fn insert_ten_keyframes(m: &mut Mapper, after: impl Fn(&Mapper)) {
        let (w, h) = (8, 8);
        for k in 0..10 {
            let eye = Vec3::new(k as f32, 0.0, 0.0);
            let camera = Camera::look_at(eye, eye + Vec3::Z, w, h, std::f32::consts::FRAC_PI_2);
            m.insert_keyframe(&vec![100; (w * h * 3) as usize], None, camera);
            after(m);
        }
    }

    #[test]
    fn keeps_at_most_max_keyframes_and_always_the_recent_window() {
        let mut m = Mapper::new(MapperConfig {
            max_keyframes: 4,
            window: 2,
            capacity: 10_000,
            ..MapperConfig::default()
        });
        insert_ten_keyframes(&mut m, |m| assert!(m.keyframes.len() <= 4));
        assert_eq!(m.keyframes.len(), 4);
        assert_eq!(m.stats.forgotten, 6);
        assert_eq!(m.stats.keyframes, 10);
        let last: Vec<f32> = m.keyframes[2..].iter().map(|k| k.camera.centre.x).collect();
        assert_eq!(last, vec![8.0, 9.0], "the recent window is never forgotten");
    }

    #[test]
    fn refinement_draws_keyframes_uniformly_and_iterate_favours_the_window() {
        let mut m = Mapper::new(MapperConfig {
            window: 2,
            capacity: 10_000,
            ..MapperConfig::default()
        });
        insert_ten_keyframes(&mut m, |_| {});
        let share_of_window = |m: &mut Mapper, uniform: bool| {
            (0..4000).filter(|_| m.pick_keyframe(uniform) >= 8).count() as f32 / 4000.0
        };
        let favoured = share_of_window(&mut m, false);
        let uniform = share_of_window(&mut m, true);
        assert!(
            (0.45..0.55).contains(&favoured),
            "iterate: half from the window, {favoured}"
        );
        assert!(
            (0.15..0.25).contains(&uniform),
            "refine: 2 of 10, {uniform}"
        );
        m.refine(3);
        assert_eq!(m.stats.iterations, 3);
    }

    fn two_gaussians(capacity: usize) -> Mapper {
        let (w, h) = (16, 16);
        let camera = Camera::look_at(Vec3::ZERO, Vec3::Z, w, h, std::f32::consts::FRAC_PI_2);
        let mut m = Mapper::new(MapperConfig {
            capacity,
            densify_every: 1,
            densify_grad_px: 0.0,
            densify_fraction: 1.0,
            split_px: 1.5,
            ..MapperConfig::default()
        });
        // zero depth everywhere: nothing to seed from, the map is only what is pushed; the
        // view brightens from left to right, so moving a Gaussian changes the loss
        let none = vec![0.0; (w * h) as usize];
        let rgb: Vec<u8> = (0..w * h).flat_map(|i| [(i % w * 16) as u8; 3]).collect();
        assert_eq!(m.insert_keyframe(&rgb, Some(&none), camera), 0);
        let splat = |x: f32, scale: f32| Splat {
            mean: Vec3::new(x, 0.0, 2.0),
            scale: Vec3::splat(scale),
            rotation: Quat::IDENTITY,
            opacity: 0.8,
            colour: Vec3::splat(0.6),
        };
        assert!(m.gaussians.push(splat(-0.3, 0.5))); // σ 2 px at fx 8: wide
        assert!(m.gaussians.push(splat(0.3, 0.05))); // σ 0.2 px: small
        m
    }

    #[test]
    fn densify_splits_wide_and_clones_small_gaussians() {
        let mut m = two_gaussians(10);
        let wide_before = m.gaussians.log_scales[0];
        m.step().unwrap();
        assert_eq!(m.gaussians.len(), 4);
        assert_eq!((m.stats.split, m.stats.cloned), (1, 1));
        // the split's halves (slot 0 and the first copy) are 1.6× narrower, the clone is not;
        // Adam's one step moves a log-scale by at most ~3 × 2e-2
        let split_copy = (2..4)
            .find(|&j| (m.gaussians.means[j].x + 0.3).abs() < 1.0 && m.gaussians.means[j].x < 0.0)
            .unwrap();
        for k in [0, split_copy] {
            let d = wide_before - m.gaussians.log_scales[k];
            assert!(
                (d - Vec3::splat(1.6f32.ln())).abs().max_element() < 0.1,
                "{d}"
            );
        }
        let clone = 5 - split_copy; // slots 2 and 3 hold the two copies
        assert!(
            (m.gaussians.log_scales[clone] - m.gaussians.log_scales[1])
                .abs()
                .max_element()
                < 0.1
        );
        // copies are sampled within the original's extent
        assert!(
            (m.gaussians.means[split_copy] - Vec3::new(-0.3, 0.0, 2.0))
                .abs()
                .max_element()
                <= 0.5 + 1e-3
        );
    }

    #[test]
    fn densify_stays_within_capacity_and_relocation_makes_room() {
        let mut m = two_gaussians(3);
        m.step().unwrap();
        assert_eq!(m.gaussians.len(), 3, "one copy fits");
        assert_eq!(m.stats.split + m.stats.cloned, 1);
        // a full map asked to seed a new view moves its weakest Gaussians out (≤ a quarter)
        m.gaussians.opacity_logits[2] = -8.0;
        m.make_room(5);
        assert_eq!(
            (m.gaussians.len(), m.stats.relocated),
            (3, 0),
            "3 / 4 rounds down to 0"
        );
        let mut big = Mapper::new(MapperConfig {
            capacity: 8,
            ..MapperConfig::default()
        });
        for k in 0..8 {
            big.gaussians.push(Splat {
                mean: Vec3::new(0.0, 0.0, 2.0 + k as f32),
                scale: Vec3::splat(0.1),
                rotation: Quat::IDENTITY,
                opacity: 0.1 + 0.1 * k as f32,
                colour: Vec3::ONE,
            });
        }
        big.make_room(1);
        assert_eq!((big.gaussians.len(), big.stats.relocated), (7, 1));
        assert!(
            big.gaussians.means.iter().all(|p| p.z > 2.5),
            "the least opaque went"
        );
    }
}
