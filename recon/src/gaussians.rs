//! The map's parameters, structure of arrays with a fixed capacity (slots are reused, never
//! reallocated in steady state), and their activations.

use crate::sh::{ShDegree, MAX_REST};
use glam::{Mat3, Quat, Vec3};

pub use crate::sh::SH_C0;

/// Per-Gaussian arrays in the map's layout, structure of arrays: a map's parameters (inside
/// [`Gaussians`]) and, as [`Grads`], their gradients — one layout, so an optimiser step and
/// a pruning pass treat both alike. Unconstrained forms are stored (log-scale, opacity
/// logit, raw quaternion, SH DC) so every optimiser step is valid.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Params {
    pub means: Vec<Vec3>,
    pub log_scales: Vec<Vec3>,
    /// `[x, y, z, w]`, not necessarily unit (normalised when used).
    pub rotations: Vec<[f32; 4]>,
    pub opacity_logits: Vec<f32>,
    /// Band-0 spherical-harmonic coefficient per colour channel.
    pub sh_dc: Vec<Vec3>,
    /// Bands 1–3 (`sh_degree.rest()` of the 15 are used, the others stay zero), per
    /// coefficient an RGB triple.
    pub sh_rest: Vec<[Vec3; MAX_REST]>,
}

/// Gradients of a map's [`Params`], entry for entry.
pub type Grads = Params;

/// Parameters of up to `capacity` Gaussians; `len` are live. The arrays are reached through
/// [`Params`] (`g.means`, `g.retain(…)`).
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussians {
    pub capacity: usize,
    pub params: Params,
    /// The highest band colour is evaluated with.
    pub sh_degree: ShDegree,
}

impl std::ops::Deref for Gaussians {
    type Target = Params;
    fn deref(&self) -> &Params {
        &self.params
    }
}

impl std::ops::DerefMut for Gaussians {
    fn deref_mut(&mut self) -> &mut Params {
        &mut self.params
    }
}

/// Keeps `v[i]` where `keep[i]`, in order; entries beyond `keep` are dropped.
pub(crate) fn retain_by<T: Copy>(v: &mut Vec<T>, keep: &[bool]) {
    let mut j = 0;
    for (i, &kept) in keep.iter().enumerate().take(v.len()) {
        if kept {
            v[j] = v[i];
            j += 1;
        }
    }
    v.truncate(j);
}

impl Params {
    pub fn len(&self) -> usize {
        self.means.len()
    }

    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// Keeps the entries for which `keep` is true, in order; arrays shorter than `keep` keep
    /// what they have of it.
    pub fn retain(&mut self, keep: &[bool]) {
        retain_by(&mut self.means, keep);
        retain_by(&mut self.log_scales, keep);
        retain_by(&mut self.rotations, keep);
        retain_by(&mut self.opacity_logits, keep);
        retain_by(&mut self.sh_dc, keep);
        retain_by(&mut self.sh_rest, keep);
    }

    /// Appends a copy of entry `i`.
    pub fn push_copy(&mut self, i: usize) {
        self.means.push(self.means[i]);
        self.log_scales.push(self.log_scales[i]);
        self.rotations.push(self.rotations[i]);
        self.opacity_logits.push(self.opacity_logits[i]);
        self.sh_dc.push(self.sh_dc[i]);
        self.sh_rest.push(self.sh_rest[i]);
    }

    /// Removes entry `i` by moving the last one into its slot.
    pub fn swap_remove(&mut self, i: usize) {
        self.means.swap_remove(i);
        self.log_scales.swap_remove(i);
        self.rotations.swap_remove(i);
        self.opacity_logits.swap_remove(i);
        self.sh_dc.swap_remove(i);
        self.sh_rest.swap_remove(i);
    }

    pub fn zeros(n: usize) -> Self {
        Params {
            means: vec![Vec3::ZERO; n],
            log_scales: vec![Vec3::ZERO; n],
            rotations: vec![[0.0; 4]; n],
            opacity_logits: vec![0.0; n],
            sh_dc: vec![Vec3::ZERO; n],
            sh_rest: vec![[Vec3::ZERO; MAX_REST]; n],
        }
    }

    /// [`Params::clear`] (gradients) for a map of `degree`: at degree 0 the SH bands 1–3 are never
    /// written (backward skips them), so they are only sized, not zeroed again — 180 bytes a
    /// Gaussian less to write per iteration.
    pub fn clear_for(&mut self, n: usize, degree: crate::sh::ShDegree) {
        for v in [&mut self.means, &mut self.log_scales, &mut self.sh_dc] {
            v.clear();
            v.resize(n, Vec3::ZERO);
        }
        self.rotations.clear();
        self.rotations.resize(n, [0.0; 4]);
        self.opacity_logits.clear();
        self.opacity_logits.resize(n, 0.0);
        if degree.rest() > 0 {
            self.sh_rest.clear();
        }
        self.sh_rest.resize(n, [Vec3::ZERO; MAX_REST]);
    }

    /// Zeroes every gradient of `n` Gaussians, SH bands 1–3 included.
    pub fn clear(&mut self, n: usize) {
        self.clear_for(n, crate::sh::ShDegree::MAX);
    }
}

/// One Gaussian in activated form, to add to a map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Splat {
    pub mean: Vec3,
    pub scale: Vec3,
    pub rotation: Quat,
    pub opacity: f32,
    /// Linear RGB in [0, 1].
    pub colour: Vec3,
}

pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

pub fn logit(p: f32) -> f32 {
    let p = p.clamp(1e-6, 1.0 - 1e-6);
    (p / (1.0 - p)).ln()
}

/// Rotation matrix of a quaternion `[x, y, z, w]` after normalisation.
pub fn rotation_matrix(q: [f32; 4]) -> Mat3 {
    Mat3::from_quat(Quat::from_array(q).normalize())
}

impl Gaussians {
    /// An empty map with view-independent colour (SH degree 0).
    pub fn with_capacity(capacity: usize) -> Self {
        Gaussians::with_sh_degree(capacity, ShDegree::ZERO)
    }

    pub fn with_sh_degree(capacity: usize, sh_degree: ShDegree) -> Self {
        Gaussians {
            capacity,
            params: Params {
                means: Vec::with_capacity(capacity),
                log_scales: Vec::with_capacity(capacity),
                rotations: Vec::with_capacity(capacity),
                opacity_logits: Vec::with_capacity(capacity),
                sh_dc: Vec::with_capacity(capacity),
                sh_rest: Vec::with_capacity(capacity),
            },
            sh_degree,
        }
    }

    /// Adds a Gaussian; `false` when the map is full.
    pub fn push(&mut self, s: Splat) -> bool {
        if self.len() >= self.capacity {
            return false;
        }
        self.means.push(s.mean);
        self.log_scales.push(Vec3::new(
            s.scale.x.max(1e-6).ln(),
            s.scale.y.max(1e-6).ln(),
            s.scale.z.max(1e-6).ln(),
        ));
        self.rotations.push(s.rotation.normalize().to_array());
        self.opacity_logits.push(logit(s.opacity));
        self.sh_dc.push((s.colour - Vec3::splat(0.5)) / SH_C0);
        self.sh_rest.push([Vec3::ZERO; MAX_REST]);
        true
    }

    /// Appends a copy of Gaussian `i`; its index, or `None` when the map is full.
    pub fn duplicate(&mut self, i: usize) -> Option<usize> {
        if self.len() >= self.capacity {
            return None;
        }
        self.params.push_copy(i);
        Some(self.len() - 1)
    }

    /// Colour of Gaussian `i` seen from `camera_centre` (view-dependent above degree 0).
    pub fn colour(&self, i: usize, camera_centre: Vec3) -> Vec3 {
        let (d, _) = crate::sh::view_direction(self.means[i], camera_centre);
        crate::sh::raw_colour(self.sh_dc[i], &self.sh_rest[i], self.sh_degree, d).max(Vec3::ZERO)
    }

    pub fn opacity(&self, i: usize) -> f32 {
        sigmoid(self.opacity_logits[i])
    }

    /// True when every parameter of Gaussian `i` is finite.
    pub fn is_finite(&self, i: usize) -> bool {
        self.means[i].is_finite()
            && self.log_scales[i].is_finite()
            && self.rotations[i].iter().all(|v| v.is_finite())
            && self.opacity_logits[i].is_finite()
            && self.sh_dc[i].is_finite()
            && self.sh_rest[i][..self.sh_degree.rest()]
                .iter()
                .all(|c| c.is_finite())
    }

    /// Scalars per Gaussian the degree uses: 14, plus 3 per SH coefficient beyond band 0.
    pub fn parameters_per_gaussian(&self) -> usize {
        14 + 3 * self.sh_degree.rest()
    }

    /// Every scalar parameter, in a fixed order (finite-difference tests, checksums).
    pub fn parameter_count(&self) -> usize {
        self.len() * self.parameters_per_gaussian()
    }

    pub fn parameter_mut(&mut self, k: usize) -> &mut f32 {
        let per = self.parameters_per_gaussian();
        let (i, f) = (k / per, k % per);
        match f {
            0..=2 => &mut self.means[i][f],
            3..=5 => &mut self.log_scales[i][f - 3],
            6..=9 => &mut self.rotations[i][f - 6],
            10 => &mut self.opacity_logits[i],
            11..=13 => &mut self.sh_dc[i][f - 11],
            _ => &mut self.sh_rest[i][(f - 14) / 3][(f - 14) % 3],
        }
    }
}

impl Params {
    /// Parameter `k` (of a gradient) in the order of [`Gaussians::parameter_mut`] for a map of `per`
    /// scalars per Gaussian ([`Gaussians::parameters_per_gaussian`]).
    pub fn parameter(&self, k: usize, per: usize) -> f32 {
        let (i, f) = (k / per, k % per);
        match f {
            0..=2 => self.means[i][f],
            3..=5 => self.log_scales[i][f - 3],
            6..=9 => self.rotations[i][f - 6],
            10 => self.opacity_logits[i],
            11..=13 => self.sh_dc[i][f - 11],
            _ => self.sh_rest[i][(f - 14) / 3][(f - 14) % 3],
        }
    }
}

/// A pinhole camera: OpenCV axes (x right, y down, z forward), pixel centres at integer
/// coordinates, `world_from_camera` as rotation and camera centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub rotation: Mat3,
    pub centre: Vec3,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    pub fn camera_from_world(&self, p: Vec3) -> Vec3 {
        self.rotation.transpose() * (p - self.centre)
    }

    /// Camera-space point of pixel `(x, y)` from a depth map of this camera's size (metres
    /// along the optical axis; None where there is no depth).
    pub fn back_project(&self, depth: &[f32], x: u32, y: u32) -> Option<Vec3> {
        let z = depth[(y * self.width + x) as usize];
        (z > 0.0).then(|| {
            Vec3::new(
                (x as f32 - self.cx) / self.fx * z,
                (y as f32 - self.cy) / self.fy * z,
                z,
            )
        })
    }

    /// The surface normal at pixel `(x, y)` in camera space, facing the camera, from central
    /// differences of the back-projected neighbours; None at the border, where a neighbour
    /// has no depth, or across a depth edge (a neighbour more than 10 % nearer or farther).
    pub fn surface_normal(&self, depth: &[f32], x: u32, y: u32) -> Option<Vec3> {
        if x == 0 || y == 0 || x + 1 >= self.width || y + 1 >= self.height {
            return None;
        }
        let p = self.back_project(depth, x, y)?;
        let near = |u, v| {
            self.back_project(depth, u, v)
                .filter(|q| (q.z - p.z).abs() < 0.1 * p.z)
        };
        let (l, r) = (near(x - 1, y)?, near(x + 1, y)?);
        let (u, d) = (near(x, y - 1)?, near(x, y + 1)?);
        let n = (r - l).cross(d - u).try_normalize()?;
        Some(if n.dot(p) > 0.0 { -n } else { n })
    }

    /// Looks from `eye` at `target` with world y up.
    pub fn look_at(eye: Vec3, target: Vec3, width: u32, height: u32, hfov_rad: f32) -> Camera {
        let forward = (target - eye).normalize();
        let right = forward.cross(Vec3::Y).normalize();
        let down = forward.cross(right);
        let fx = (width as f32 / 2.0) / (hfov_rad / 2.0).tan();
        Camera {
            rotation: Mat3::from_cols(right, down, forward),
            centre: eye,
            fx,
            fy: fx,
            cx: (width as f32 - 1.0) / 2.0,
            cy: (height as f32 - 1.0) / 2.0,
            width,
            height,
        }
    }
}
