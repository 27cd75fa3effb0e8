//! project: 3D covariance → 2D conic, frustum and near-plane culling, radius.

use super::{Cutoffs, COV2D_DILATION, NEAR_M};
use crate::gaussians::{rotation_matrix, Camera, Gaussians};
use glam::{Mat3, Vec2, Vec3};

/// A Gaussian as the rasterizer sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projected {
    pub index: u32,
    /// Pixel coordinates of the mean.
    pub uv: Vec2,
    /// Camera-space z, metres.
    pub depth: f32,
    /// Inverse 2D covariance `(a, b, c)` for `[[a, b], [b, c]]`.
    pub conic: Vec3,
    /// Extent ([`Cutoffs::extent`] σ), pixels.
    pub radius: f32,
    pub colour: Vec3,
    pub opacity: f32,
}

/// World covariance `R S Sᵀ Rᵀ`.
pub fn covariance_world(g: &Gaussians, i: usize) -> Mat3 {
    let r = rotation_matrix(g.rotations[i]);
    let s = Mat3::from_diagonal(g.log_scales[i].exp());
    let m = r * s;
    m * m.transpose()
}

/// How far beyond the image edge, as a share of the half-width's tangent, the projection's
/// linearisation is trusted. Beyond it the Jacobian is taken at the clamped tangent (as 3DGS
/// does): a Gaussian beside the camera, just past the near plane, would otherwise get a
/// Jacobian of fx·x/z² and a splat that covers the whole frame.
pub const TANGENT_MARGIN: f32 = 0.3;

/// `x/z` and `y/z` clamped to the image's tangents plus the margin, and whether each was
/// inside (its derivative passes through).
pub fn clamped_tangents(cam: &Camera, p: Vec3) -> (Vec2, [bool; 2]) {
    let (w, h) = (cam.width as f32, cam.height as f32);
    let clamp = |t: f32, c: f32, f: f32, side: f32| {
        let margin = TANGENT_MARGIN * side / (2.0 * f);
        let (lo, hi) = ((-0.5 - c) / f - margin, (side - 0.5 - c) / f + margin);
        // max/min, not clamp: limits from a degenerate camera (NaN) pass t through, never panic
        (t.max(lo).min(hi), (lo..=hi).contains(&t))
    };
    let (tx, ix) = clamp(p.x / p.z, cam.cx, cam.fx, w);
    let (ty, iy) = clamp(p.y / p.z, cam.cy, cam.fy, h);
    (Vec2::new(tx, ty), [ix, iy])
}

/// Jacobian of the pinhole projection at camera-space point `p` (rows: u, v), taken at the
/// clamped tangents ([`clamped_tangents`]).
pub fn projection_jacobian(cam: &Camera, p: Vec3) -> [Vec3; 2] {
    let iz = 1.0 / p.z;
    let (t, _) = clamped_tangents(cam, p);
    [
        Vec3::new(cam.fx * iz, 0.0, -cam.fx * t.x * iz),
        Vec3::new(0.0, cam.fy * iz, -cam.fy * t.y * iz),
    ]
}

/// 2D covariance `(A, B, C)` of `J W Σ Wᵀ Jᵀ + dilation·I`.
pub fn covariance_2d(cam: &Camera, p: Vec3, cov_world: Mat3) -> Vec3 {
    let w = cam.rotation.transpose();
    let cov_c = w * cov_world * w.transpose();
    let [j0, j1] = projection_jacobian(cam, p);
    let t0 = cov_c * j0;
    let t1 = cov_c * j1;
    Vec3::new(
        j0.dot(t0) + COV2D_DILATION,
        j0.dot(t1),
        j1.dot(t1) + COV2D_DILATION,
    )
}

/// Projects every live Gaussian; culled ones are left out.
pub fn project(g: &Gaussians, cam: &Camera, cutoffs: &Cutoffs, out: &mut Vec<Projected>) {
    out.clear();
    for i in 0..g.len() {
        let p = cam.camera_from_world(g.means[i]);
        if p.z < NEAR_M {
            continue;
        }
        let cov = covariance_2d(cam, p, covariance_world(g, i));
        let det = cov.x * cov.z - cov.y * cov.y;
        if det <= 0.0 || !det.is_finite() {
            continue;
        }
        let conic = Vec3::new(cov.z / det, -cov.y / det, cov.x / det);
        let mid = 0.5 * (cov.x + cov.z);
        let lambda = mid + (mid * mid - det).max(0.1).sqrt();
        let opacity = g.opacity(i);
        let Some(extent) = cutoffs.extent(opacity) else {
            continue;
        };
        let radius = (extent * lambda.sqrt()).ceil();
        let uv = Vec2::new(cam.fx * p.x / p.z + cam.cx, cam.fy * p.y / p.z + cam.cy);
        if uv.x + radius < 0.0
            || uv.y + radius < 0.0
            || uv.x - radius > cam.width as f32 - 1.0
            || uv.y - radius > cam.height as f32 - 1.0
        {
            continue;
        }
        out.push(Projected {
            index: i as u32,
            uv,
            depth: p.z,
            conic,
            radius,
            colour: g.colour(i, cam.centre),
            opacity,
        });
    }
}
