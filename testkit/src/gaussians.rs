//! Random Gaussian scenes for the splatting tests and benchmarks: one generator, its
//! distribution set by a [`SceneSpec`] (each test file keeps the spread it was tuned on).

use glam::{Quat, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::ops::Range;
use vantage_recon::cpu::{
    bin_tiles, project, rasterize, Cutoffs, Pass, PixelGrads, Projected, Rendered, Tiles,
};
use vantage_recon::gaussians::{Camera, Gaussians, Grads, Splat};
use vantage_recon::sh::ShDegree;

/// How a random scene is drawn.
#[derive(Debug, Clone)]
pub struct SceneSpec {
    /// Means uniform in ±this box.
    pub half_extent: Vec3,
    /// Scales: per axis from this range, or (with `aspect`) one scale `s` from it and the
    /// other two axes `s · aspect`.
    pub scale: Range<f32>,
    pub aspect: Option<Range<f32>>,
    /// Euler angles uniform in ±this, radians.
    pub rotation: f32,
    pub opacity: Range<f32>,
    /// Colour channels from this range (`None`: uniform in [0, 1)).
    pub colour: Option<Range<f32>>,
    /// SH bands 1–3 (above degree 0) uniform in ±this, per channel or (`grey`) one value.
    pub sh_rest: f32,
    pub sh_grey: bool,
}

/// The CPU reference's forward pass (project → bin → rasterize) of `g` from `cam`: its
/// splats, tile lists and render.
pub fn reference_render(
    g: &Gaussians,
    cam: &Camera,
    bg: Vec3,
    cutoffs: &Cutoffs,
) -> (Vec<Projected>, Tiles, Rendered) {
    let mut splats = Vec::new();
    project(g, cam, cutoffs, &mut splats);
    let mut tiles = Tiles::default();
    bin_tiles(&splats, cam.width, cam.height, &mut tiles);
    let mut out = Rendered::default();
    let pass = Pass::new(&splats, &tiles, bg, cutoffs);
    rasterize(pass, cam.width, cam.height, &mut out);
    (splats, tiles, out)
}

/// `n` random Gaussians at SH `degree`, drawn as `spec` says from a ChaCha8 seeded by `seed`.
pub fn random_gaussians(seed: u64, n: usize, degree: u32, spec: &SceneSpec) -> Gaussians {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut g = Gaussians::with_sh_degree(n, ShDegree::new(degree).expect("degree 0..=3"));
    let axis = |rng: &mut ChaCha8Rng, h: f32| rng.random_range(-h..h);
    for _ in 0..n {
        let e = spec.half_extent;
        let mean = Vec3::new(
            axis(&mut rng, e.x),
            axis(&mut rng, e.y),
            axis(&mut rng, e.z),
        );
        let scale = match &spec.aspect {
            None => Vec3::new(
                rng.random_range(spec.scale.clone()),
                rng.random_range(spec.scale.clone()),
                rng.random_range(spec.scale.clone()),
            ),
            Some(a) => {
                let s = rng.random_range(spec.scale.clone());
                Vec3::new(
                    s,
                    s * rng.random_range(a.clone()),
                    s * rng.random_range(a.clone()),
                )
            }
        };
        let r = spec.rotation;
        let rotation = Quat::from_euler(
            glam::EulerRot::XYZ,
            rng.random_range(-r..r),
            rng.random_range(-r..r),
            rng.random_range(-r..r),
        );
        let opacity = rng.random_range(spec.opacity.clone());
        let colour = match &spec.colour {
            Some(c) => Vec3::new(
                rng.random_range(c.clone()),
                rng.random_range(c.clone()),
                rng.random_range(c.clone()),
            ),
            None => Vec3::new(rng.random(), rng.random(), rng.random()),
        };
        g.push(Splat {
            mean,
            scale,
            rotation,
            opacity,
            colour,
        });
    }
    let rest = g.sh_degree.rest();
    let s = spec.sh_rest;
    for coeffs in &mut g.sh_rest {
        for c in &mut coeffs[..rest] {
            *c = if spec.sh_grey {
                Vec3::splat(rng.random_range(-s..s))
            } else {
                Vec3::new(
                    rng.random_range(-s..s),
                    rng.random_range(-s..s),
                    rng.random_range(-s..s),
                )
            };
        }
    }
    g
}

/// Moves the first `count` Gaussians beside `cam`'s view, where the projection's tangent is
/// clamped: x/z (even indices) or y/z (odd) at 1.5–2 times the half-image tangent, either
/// side, depth `z`. Their footprints can still reach the image; before the clamp such a
/// Gaussian near the camera plane became a splat covering the frame.
pub fn place_beside(g: &mut Gaussians, cam: &Camera, count: usize, z: Range<f32>, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let half = Vec3::new(
        cam.width as f32 / (2.0 * cam.fx),
        cam.height as f32 / (2.0 * cam.fy),
        0.0,
    );
    for i in 0..count.min(g.len()) {
        let depth = rng.random_range(z.clone());
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let far = side * rng.random_range(1.5..2.0);
        let near = rng.random_range(-0.5..0.5);
        let t = if i % 2 == 0 {
            Vec3::new(far * half.x, near * half.y, 1.0)
        } else {
            Vec3::new(near * half.x, far * half.y, 1.0)
        };
        g.means[i] = cam.centre + cam.rotation * (t * depth);
    }
}

/// Random per-pixel loss gradients (or loss weights): colour uniform in [−1, 1]³, then depth
/// uniform in [−`depth`, `depth`], drawn in that order from `seed`.
pub fn random_pixel_grads(seed: u64, pixels: usize, depth: f32) -> PixelGrads {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut unit = || rng.random_range(-1.0f32..1.0);
    let colour = (0..pixels)
        .map(|_| Vec3::new(unit(), unit(), unit()))
        .collect();
    PixelGrads {
        colour,
        depth: (0..pixels)
            .map(|_| rng.random_range(-depth..depth))
            .collect(),
    }
}

/// Three Gaussians with every field distinct (SH bands `(1, 2, 3) · (100 i + k)` for
/// Gaussian `i`, coefficient `k`), for file-format tests: a value in the wrong place shows.
pub fn three_splats(degree: u32) -> Gaussians {
    let mut g = Gaussians::with_sh_degree(4, ShDegree::new(degree).unwrap());
    for i in 0..3 {
        let f = i as f32;
        g.push(Splat {
            mean: Vec3::new(f, 0.5 - f, 2.0 + f),
            scale: Vec3::new(0.1, 0.2, 0.3) * (1.0 + f),
            rotation: Quat::from_rotation_y(0.3 * f),
            opacity: 0.2 + 0.3 * f,
            colour: Vec3::new(0.2, 0.4, 0.8),
        });
    }
    let rest = g.sh_degree.rest();
    for (i, coeffs) in g.sh_rest.iter_mut().enumerate() {
        for (k, c) in coeffs[..rest].iter_mut().enumerate() {
            *c = Vec3::new(1.0, 2.0, 3.0) * (100 * i + k) as f32;
        }
    }
    g
}

/// Every parameter's gradient in `got` and in `want` (both in `g`'s layout) as
/// `(index, got, want)`, and the largest |want|: what a gradient comparison scales by.
pub fn gradient_pairs(g: &Gaussians, got: &Grads, want: &Grads) -> (Vec<(usize, f32, f32)>, f32) {
    let per = g.parameters_per_gaussian();
    let pairs: Vec<_> = (0..g.parameter_count())
        .map(|k| (k, got.parameter(k, per), want.parameter(k, per)))
        .collect();
    let scale = pairs.iter().map(|p| p.2.abs()).fold(0.0f32, f32::max);
    (pairs, scale)
}

/// Asserts that every gradient in `got` is within `tolerance` × the largest |want| of
/// `want`'s, and that `want` is not all zero (`what`: the case, for the failure).
pub fn assert_gradients_within(
    g: &Gaussians,
    got: &Grads,
    want: &Grads,
    tolerance: f32,
    what: &str,
) {
    let (pairs, scale) = gradient_pairs(g, got, want);
    assert!(scale > 0.0, "{what}: no gradient");
    for (k, a, b) in pairs {
        assert!(
            (a - b).abs() <= tolerance * scale,
            "{what}, parameter {k}: {a} vs {b} (largest {scale})"
        );
    }
}
