//! The embedded simulator: scenes (glTF or procedural), a wgpu renderer, a Habitat-style
//! agent with sliding collision, held-out evaluation poses and surface coverage.

pub mod agent;
pub mod gltf_load;
pub mod navmesh;
pub mod procedural;
pub mod render;
pub mod scene;

use crate::wire::{Intrinsics, Pose, Primitive};
use agent::{AgentConfig, AgentState, Motion};
use glam::Vec3;
use navmesh::FreeSpace;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use render::{Gpu, RenderError, Renderer};
use scene::Scene;
use std::path::PathBuf;
use std::sync::Arc;
use thiserror::Error;

/// Which scene to simulate: a glTF file or a procedural seed (`procedural:7`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SceneSource {
    File(PathBuf),
    Procedural(u64),
}

impl std::str::FromStr for SceneSource {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        if let Some(seed) = s.strip_prefix("procedural:") {
            return seed
                .parse()
                .map(SceneSource::Procedural)
                .map_err(|_| SimError::SceneSpec(s.to_string()));
        }
        Ok(SceneSource::File(PathBuf::from(s)))
    }
}

impl std::fmt::Display for SceneSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SceneSource::File(p) => write!(f, "{}", p.display()),
            SceneSource::Procedural(s) => write!(f, "procedural:{s}"),
        }
    }
}

impl SceneSource {
    pub fn load(&self) -> Result<Scene, SimError> {
        match self {
            SceneSource::File(p) => Ok(gltf_load::load_room(&crate::assets::resolve(p))?),
            SceneSource::Procedural(seed) => Ok(procedural::generate(*seed)?.0),
        }
    }

    /// Seed of the procedural surface detail: the procedural seed, or a hash of the file name.
    pub fn detail_seed(&self) -> u32 {
        match self {
            SceneSource::Procedural(s) => *s as u32,
            SceneSource::File(p) => {
                p.file_name()
                    .map(|n| {
                        n.as_encoded_bytes()
                            .iter()
                            .fold(2166136261u32, |h, &b| (h ^ b as u32).wrapping_mul(16777619))
                    })
                    .unwrap_or(0)
                    & 0xffff
            }
        }
    }
}

#[derive(Debug, Error)]
pub enum SimError {
    #[error("scene spec {0:?} is not understood; use a .glb/.gltf path or procedural:SEED")]
    SceneSpec(String),
    #[error(transparent)]
    Load(#[from] gltf_load::LoadError),
    #[error(transparent)]
    Procedural(#[from] procedural::ProceduralError),
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error("scene {0} has no walkable free space at camera height (is it a room, with a floor?)")]
    NoFreeSpace(String),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    pub width: u32,
    pub height: u32,
    pub hfov_rad: f32,
    pub agent: AgentConfig,
    /// Render at this many times the size in each axis and box-filter down (1 = off): a
    /// camera integrates light over each pixel, while the rasteriser point-samples textures
    /// without mipmaps, so small frames alias and no single 3D scene explains all views of
    /// them exactly. 4 makes 64² views a 3DGS map can fit to > 30 dB (recon/README.md).
    pub supersample: u32,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            width: 256,
            height: 256,
            hfov_rad: 90f32.to_radians(),
            agent: AgentConfig::default(),
            supersample: 1,
        }
    }
}

impl SimConfig {
    /// The defaults at `width × height`.
    pub fn sized(width: u32, height: u32) -> Self {
        SimConfig {
            width,
            height,
            ..SimConfig::default()
        }
    }

    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics::from_hfov(self.width, self.height, self.hfov_rad)
    }
}

/// Box-filters a `ss`× larger RGB8 + depth render to `width × height`: colour averaged,
/// depth averaged over the valid (> 0) samples, 0 where none is.
fn box_filter(
    big_rgb: &[u8],
    big_depth: &[f32],
    width: u32,
    height: u32,
    ss: u32,
    rgb: &mut [u8],
    depth_m: &mut [f32],
) {
    let (w, ss) = (width as usize, ss as usize);
    let big_w = w * ss;
    for y in 0..height as usize {
        for x in 0..w {
            let (mut acc, mut d, mut nd) = ([0u32; 3], 0.0f32, 0u32);
            for dy in 0..ss {
                for dx in 0..ss {
                    let i = (y * ss + dy) * big_w + x * ss + dx;
                    for (a, v) in acc.iter_mut().zip(&big_rgb[3 * i..3 * i + 3]) {
                        *a += *v as u32;
                    }
                    if big_depth[i] > 0.0 {
                        d += big_depth[i];
                        nd += 1;
                    }
                }
            }
            let o = y * w + x;
            let n = (ss * ss) as u32;
            for (c, a) in rgb[3 * o..3 * o + 3].iter_mut().zip(acc) {
                *c = ((a + n / 2) / n) as u8;
            }
            depth_m[o] = if nd > 0 { d / nd as f32 } else { 0.0 };
        }
    }
}

/// One rendered observation.
#[derive(Debug, Clone)]
pub struct Observation {
    pub world_from_camera: Pose,
    pub rgb: Vec<u8>,
    pub depth_m: Vec<f32>,
}

pub struct Simulator {
    pub scene: Scene,
    pub free: FreeSpace,
    pub config: SimConfig,
    pub agent: AgentState,
    pub source: SceneSource,
    renderer: Renderer,
    episode_seed: u64,
    /// Full-size colour and depth when supersampling.
    scratch: std::sync::Mutex<(Vec<u8>, Vec<f32>)>,
}

impl Simulator {
    pub fn new(source: &SceneSource, config: SimConfig, seed: u64) -> Result<Self, SimError> {
        let gpu = Arc::new(Gpu::new().map_err(RenderError::from)?);
        Self::with_gpu(gpu, source, config, seed)
    }

    /// The device the simulator renders on, for the mapper to share.
    pub fn gpu(&self) -> &Arc<Gpu> {
        self.renderer.gpu()
    }

    pub fn with_gpu(
        gpu: Arc<Gpu>,
        source: &SceneSource,
        config: SimConfig,
        seed: u64,
    ) -> Result<Self, SimError> {
        let scene = source.load()?;
        let free = FreeSpace::build(&scene, config.agent.radius_m);
        if free.free_area_m2() <= 0.0 {
            return Err(SimError::NoFreeSpace(source.to_string()));
        }
        let ss = config.supersample.max(1);
        let renderer = Renderer::new(
            gpu,
            &scene,
            config.width * ss,
            config.height * ss,
            source.detail_seed(),
        )?;
        let big = (config.width * ss * config.height * ss) as usize;
        let scratch = if ss > 1 {
            (vec![0u8; big * 3], vec![0f32; big])
        } else {
            (Vec::new(), Vec::new())
        };
        let mut sim = Simulator {
            agent: AgentState {
                position_xz: glam::Vec2::ZERO,
                yaw_rad: 0.0,
            },
            scene,
            free,
            config,
            source: source.clone(),
            renderer,
            episode_seed: seed,
            scratch: std::sync::Mutex::new(scratch),
        };
        sim.reset(seed);
        Ok(sim)
    }

    pub fn adapter(&self) -> String {
        self.renderer.adapter()
    }

    /// A seeded start pose at a free position (0.4 m clear of obstacles where the scene allows)
    /// with a random heading.
    pub fn reset(&mut self, seed: u64) {
        self.episode_seed = seed;
        let mut rng =
            ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x0053_5441_5254);
        let p = self
            .free
            .sample_free(&mut rng)
            .expect("checked non-empty at construction");
        self.agent = AgentState {
            position_xz: p,
            yaw_rad: rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
        };
    }

    pub fn episode_seed(&self) -> u64 {
        self.episode_seed
    }

    pub fn pose(&self) -> Pose {
        self.agent
            .world_from_camera(self.free.floor_y, &self.config.agent)
    }

    pub fn step(&mut self, primitive: Primitive) -> Motion {
        agent::apply(
            &mut self.agent,
            primitive,
            1.0,
            &self.config.agent,
            &self.free,
        )
    }

    /// Applies a fraction of a primitive (real-time mode).
    pub fn step_partial(&mut self, primitive: Primitive, fraction: f32) -> Motion {
        agent::apply(
            &mut self.agent,
            primitive,
            fraction,
            &self.config.agent,
            &self.free,
        )
    }

    /// Renders the current view into preallocated buffers.
    pub fn render_into(&self, rgb: &mut [u8], depth_m: &mut [f32]) -> Result<(), RenderError> {
        self.render_at_into(&self.pose(), rgb, depth_m)
    }

    /// Ground-truth rendering at any pose.
    pub fn render_at_into(
        &self,
        pose: &Pose,
        rgb: &mut [u8],
        depth_m: &mut [f32],
    ) -> Result<(), RenderError> {
        let ss = self.config.supersample.max(1);
        if ss == 1 {
            return self
                .renderer
                .render(pose, &self.config.intrinsics(), rgb, depth_m);
        }
        let c = &self.config;
        let k = Intrinsics::from_hfov(c.width * ss, c.height * ss, c.hfov_rad);
        let mut scratch = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let (big_rgb, big_depth) = &mut *scratch;
        self.renderer.render(pose, &k, big_rgb, big_depth)?;
        box_filter(big_rgb, big_depth, c.width, c.height, ss, rgb, depth_m);
        Ok(())
    }

    pub fn render_at(&self, pose: &Pose) -> Result<Observation, RenderError> {
        let n = (self.config.width * self.config.height) as usize;
        let mut obs = Observation {
            world_from_camera: *pose,
            rgb: vec![0; n * 3],
            depth_m: vec![0.0; n],
        };
        self.render_at_into(pose, &mut obs.rgb, &mut obs.depth_m)?;
        Ok(obs)
    }

    pub fn observe(&self) -> Result<Observation, RenderError> {
        self.render_at(&self.pose())
    }

    /// A camera pose drawn with `seed` where the agent could stand: a free position at
    /// camera height, a uniform heading (the control service's navigable views).
    pub fn navigable_pose(&self, seed: u64) -> Pose {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x004e_4156_4947_4142);
        let p = self
            .free
            .sample_free(&mut rng)
            .expect("non-empty free space");
        let yaw = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
        self.camera_standing_at(p, yaw)
    }

    /// The camera of an agent standing at `position_xz` (on the floor) turned by `yaw_rad`.
    fn camera_standing_at(&self, position_xz: glam::Vec2, yaw_rad: f32) -> Pose {
        AgentState {
            position_xz,
            yaw_rad,
        }
        .world_from_camera(self.free.floor_y, &self.config.agent)
    }

    /// A seeded set of held-out poses: free positions at camera height, random yaw, at least
    /// `min_distance_m` from `start` (relaxed step by step if the scene is too small).
    pub fn held_out_poses(
        &self,
        count: usize,
        seed: u64,
        start_xz: glam::Vec2,
        min_distance_m: f32,
    ) -> Vec<Pose> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0048_454c_444f_5554);
        let mut poses = Vec::with_capacity(count);
        let mut min_d = min_distance_m;
        let mut tries = 0;
        while poses.len() < count {
            let p = self
                .free
                .sample_free(&mut rng)
                .expect("non-empty free space");
            tries += 1;
            if tries % 200 == 0 {
                min_d *= 0.8;
            }
            if p.distance(start_xz) < min_d {
                continue;
            }
            let yaw = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
            poses.push(self.camera_standing_at(p, yaw));
        }
        poses
    }
}

/// A point on the scene's surface and its triangle's unit normal (sign arbitrary: meshes
/// are drawn double-sided).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    pub position: Vec3,
    pub normal: Vec3,
}

/// Points sampled uniformly (by area) on the scene's surface, for coverage and completion.
pub fn sample_surface(scene: &Scene, count: usize, seed: u64) -> Vec<SurfacePoint> {
    let mut cumulative = Vec::with_capacity(scene.surface_triangle_count());
    let mut total = 0.0f64;
    for t in 0..scene.surface_triangle_count() {
        let [a, b, c] = scene.triangle(t);
        total += ((b - a).cross(c - a).length() / 2.0) as f64;
        cumulative.push(total);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5355_5246);
    (0..count)
        .map(|_| {
            let x = rng.random_range(0.0..total);
            let t = cumulative
                .partition_point(|&c| c < x)
                .min(cumulative.len() - 1);
            let [a, b, c] = scene.triangle(t);
            let (mut u, mut v) = (rng.random::<f32>(), rng.random::<f32>());
            if u + v > 1.0 {
                u = 1.0 - u;
                v = 1.0 - v;
            }
            SurfacePoint {
                position: a + (b - a) * u + (c - a) * v,
                normal: (b - a).cross(c - a).normalize_or_zero(),
            }
        })
        .collect()
}

/// How close and how square-on a frame must see a surface point for it to count: a wall
/// glimpsed at 8 m or at a grazing angle is in view but not reconstructable from that view.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ViewLimits {
    /// Largest camera–point distance, metres.
    pub max_distance_m: f32,
    /// Largest angle between the viewing ray and the surface normal, degrees.
    pub max_angle_deg: f32,
}

impl ViewLimits {
    /// Anything in view and in front of its depth counts.
    pub const ANY: ViewLimits = ViewLimits {
        max_distance_m: f32::INFINITY,
        max_angle_deg: 90.0,
    };
}

impl Default for ViewLimits {
    fn default() -> Self {
        ViewLimits::ANY
    }
}

/// Marks in `seen` the surface points visible in a frame: in front of the camera, inside the
/// image, within 3 cm (plus 1 % of range) of the rendered depth at their pixel, and inside
/// `limits`.
#[allow(clippy::too_many_arguments)]
pub fn mark_visible(
    points: &[SurfacePoint],
    seen: &mut [bool],
    pose: &Pose,
    k: &Intrinsics,
    width: u32,
    height: u32,
    depth_m: &[f32],
    limits: &ViewLimits,
) {
    let camera_from_world = render::world_from_camera_matrix(pose).inverse();
    let centre = pose.translation();
    let min_cos = limits.max_angle_deg.to_radians().cos();
    for (p, s) in points.iter().zip(seen.iter_mut()) {
        if *s {
            continue;
        }
        let pc = camera_from_world.transform_point3(p.position);
        let Some(uv) = k.project(pc) else { continue };
        let (u, v) = (uv.x.round(), uv.y.round());
        if u < 0.0 || v < 0.0 || u >= width as f32 || v >= height as f32 {
            continue;
        }
        let d = depth_m[v as usize * width as usize + u as usize];
        if d <= 0.0 || (pc.z - d).abs() >= 0.03 + 0.01 * d {
            continue;
        }
        let ray = p.position - centre;
        let range = ray.length();
        if range > limits.max_distance_m
            || (limits.max_angle_deg < 90.0 && ray.dot(p.normal).abs() < min_cos * range)
        {
            continue;
        }
        *s = true;
    }
}
