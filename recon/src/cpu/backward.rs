//! backward: per pixel back to front, gradients into projected-space accumulators per splat,
//! then chained through projection, covariance, scale, rotation, opacity and colour to the
//! stored parameters.

use super::rasterize::{power, Rendered, TILE};
use super::{Cutoffs, Pass, Projected, ALPHA_MAX};
use crate::cpu::project::{clamped_tangents, covariance_world, projection_jacobian};
use crate::gaussians::{rotation_matrix, Camera, Gaussians, Grads};
use glam::{Mat3, Quat, Vec2, Vec3};

/// Gradient of the loss with respect to the rendered outputs, per pixel.
#[derive(Debug, Clone, Default)]
pub struct PixelGrads {
    pub colour: Vec<Vec3>,
    pub depth: Vec<f32>,
}

/// Gradients in projected space, per projected splat.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct SplatGrad {
    pub(crate) uv: Vec2,
    pub(crate) conic: Vec3,
    pub(crate) opacity: f32,
    pub(crate) colour: Vec3,
    pub(crate) depth: f32,
}

impl SplatGrad {
    pub(crate) fn add(&mut self, o: &SplatGrad) {
        self.uv += o.uv;
        self.conic += o.conic;
        self.opacity += o.opacity;
        self.colour += o.colour;
        self.depth += o.depth;
    }
}

fn outer(a: Vec3, b: Vec3) -> Mat3 {
    Mat3::from_cols(a * b.x, a * b.y, a * b.z)
}

fn at(m: &Mat3, i: usize, j: usize) -> f32 {
    m.col(j)[i]
}

/// Accumulates `∂L/∂parameters` into `grads` (which must have `g.len()` entries), in
/// [`super::BANDS`] bands of tile rows, one thread each.
pub fn backward(
    g: &Gaussians,
    cam: &Camera,
    pass: Pass,
    rendered: &Rendered,
    dl: &PixelGrads,
    grads: &mut Grads,
) {
    backward_in_bands(g, cam, pass, rendered, dl, super::BANDS, grads);
}

/// [`backward`] with the band count given (1 = one thread; the benchmark's baseline). Each
/// band sums its pixels' contributions per splat; the bands' sums are added in band order,
/// so the result depends on `bands` only at rounding level and not on the machine.
pub fn backward_in_bands(
    g: &Gaussians,
    cam: &Camera,
    pass: Pass,
    rendered: &Rendered,
    dl: &PixelGrads,
    bands: usize,
    grads: &mut Grads,
) {
    let (splats, tiles) = (pass.splats, pass.tiles);
    let (w, h) = (rendered.width, rendered.height);
    let rows = super::rasterize::band_rows(tiles.tiles_y, bands);
    let mut per_band: Vec<Vec<SplatGrad>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..h.div_ceil(rows.max(1)))
            .map(|b| {
                let (y0, y1) = (b * rows, ((b + 1) * rows).min(h));
                scope.spawn(move || {
                    let mut sg = vec![SplatGrad::default(); splats.len()];
                    for y in y0..y1 {
                        for x in 0..w {
                            pixel_backward(&pass, rendered, dl, x, y, &mut sg);
                        }
                    }
                    sg
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|handle| handle.join().expect("a backward band panicked"))
            .collect()
    });
    sum_bands_and_chain(g, cam, splats, &mut per_band, grads);
}

/// One pixel's back-to-front state (3DGS's recurrence) and the loss gradient at it.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Unblending {
    t: f32,
    accum_c: Vec3,
    accum_d: f32,
    last_alpha: f32,
    last_colour: Vec3,
    last_depth: f32,
    dc: Vec3,
    dd: f32,
    final_t: f32,
    bg_dot: f32,
}

impl Unblending {
    /// The state at the back of a pixel that ended with transmittance `final_t`, whose
    /// colour and depth have loss gradients `dc`, `dd`.
    pub(crate) fn new(final_t: f32, dc: Vec3, dd: f32, background: Vec3) -> Self {
        Unblending {
            t: final_t,
            dc,
            dd,
            final_t,
            bg_dot: background.dot(dc),
            ..Default::default()
        }
    }
}

/// Takes splat `s` at pixel offset `(dx, dy)` back out of `px`, adding its screen-space
/// gradient into `g` — the one back-to-front step the reference and the footprint path
/// share. `p_cut` as in [`super::rasterize::blend`]. False when the pair is under the cut-off
/// (nothing changed).
#[inline(always)]
pub(crate) fn unblend(
    px: &mut Unblending,
    s: &Projected,
    dx: f32,
    dy: f32,
    cutoffs: &Cutoffs,
    p_cut: f32,
    g: &mut SplatGrad,
) -> bool {
    let p = power(s.conic, dx, dy);
    if p > 0.0 || p < p_cut {
        return false;
    }
    let gauss = p.exp();
    let raw = s.opacity * gauss;
    let alpha = raw.min(ALPHA_MAX);
    if alpha < cutoffs.alpha_min {
        return false;
    }
    px.t /= 1.0 - alpha;
    let weight = alpha * px.t;
    g.colour += px.dc * weight;
    g.depth += px.dd * weight;
    px.accum_c = px.last_colour * px.last_alpha + px.accum_c * (1.0 - px.last_alpha);
    px.accum_d = px.last_depth * px.last_alpha + px.accum_d * (1.0 - px.last_alpha);
    px.last_alpha = alpha;
    px.last_colour = s.colour;
    px.last_depth = s.depth;
    let mut dl_dalpha =
        ((s.colour - px.accum_c).dot(px.dc) + (s.depth - px.accum_d) * px.dd) * px.t;
    dl_dalpha += -px.final_t / (1.0 - alpha) * px.bg_dot;
    if raw > ALPHA_MAX {
        return true; // clamped: no gradient through alpha
    }
    g.opacity += gauss * dl_dalpha;
    let dl_dp = s.opacity * gauss * dl_dalpha;
    g.conic += dl_dp * Vec3::new(-0.5 * dx * dx, -dx * dy, -0.5 * dy * dy);
    g.uv += dl_dp
        * Vec2::new(
            s.conic.x * dx + s.conic.y * dy,
            s.conic.y * dx + s.conic.z * dy,
        );
    true
}

/// One pixel back to front: its contributions to the splats' screen-space gradients.
#[allow(clippy::too_many_arguments)]
fn pixel_backward(
    pass: &Pass,
    rendered: &Rendered,
    dl: &PixelGrads,
    x: u32,
    y: u32,
    sg: &mut [SplatGrad],
) {
    let (splats, tiles, background, cutoffs) =
        (pass.splats, pass.tiles, pass.background, pass.cutoffs);
    let i = (y * rendered.width + x) as usize;
    let tile = (y / TILE) * tiles.tiles_x + x / TILE;
    let (start, _) = tiles.ranges[tile as usize];
    let mut px = Unblending::new(rendered.final_t[i], dl.colour[i], dl.depth[i], background);
    for k in (0..rendered.last[i]).rev() {
        let j = tiles.lists[(start + k) as usize] as usize;
        let s = &splats[j];
        let (dx, dy) = (x as f32 - s.uv.x, y as f32 - s.uv.y);
        unblend(&mut px, s, dx, dy, cutoffs, f32::NEG_INFINITY, &mut sg[j]);
    }
}

/// Adds the bands' screen-space sums into the first, in band order (so the result does not
/// depend on the machine), and chains the total to the parameters.
pub(crate) fn sum_bands_and_chain(
    g: &Gaussians,
    cam: &Camera,
    splats: &[Projected],
    bands: &mut [Vec<SplatGrad>],
    grads: &mut Grads,
) {
    let Some((total, rest)) = bands.split_first_mut() else {
        return;
    };
    for band in rest.iter() {
        for (t, part) in total.iter_mut().zip(band) {
            t.add(part);
        }
    }
    chain_all(g, cam, splats, total, grads);
}

/// Chains each projected splat's screen-space sum (`sums[i]` for `splats[i]`) to the stored
/// parameters.
pub(crate) fn chain_all(
    g: &Gaussians,
    cam: &Camera,
    splats: &[Projected],
    sums: &[SplatGrad],
    grads: &mut Grads,
) {
    for (s, d) in splats.iter().zip(sums) {
        chain_to_parameters(g, cam, s, d, grads);
    }
}

fn chain_to_parameters(g: &Gaussians, cam: &Camera, s: &Projected, d: &SplatGrad, out: &mut Grads) {
    let i = s.index as usize;
    // colour = max(0, 0.5 + Σ c_k Y_k(view direction))
    let colour = crate::sh::colour_backward(
        g.sh_dc[i],
        &g.sh_rest[i],
        g.sh_degree,
        g.means[i],
        cam.centre,
        d.colour,
    );
    out.sh_dc[i] += colour.dc;
    if g.sh_degree.rest() > 0 {
        for (o, c) in out.sh_rest[i].iter_mut().zip(&colour.rest) {
            *o += *c;
        }
    }
    out.means[i] += colour.mean;
    // opacity = σ(logit)
    out.opacity_logits[i] += d.opacity * s.opacity * (1.0 - s.opacity);

    let wmat = cam.rotation.transpose();
    let p = wmat * (g.means[i] - cam.centre);
    let (z, z2, z3) = (p.z, p.z * p.z, p.z * p.z * p.z);
    let mut grad_p = Vec3::new(
        cam.fx / z * d.uv.x,
        cam.fy / z * d.uv.y,
        -cam.fx * p.x / z2 * d.uv.x - cam.fy * p.y / z2 * d.uv.y + d.depth,
    );

    // conic = Σ2⁻¹: ∂L/∂Σ2 = −M G M, G the entrywise gradient (off-diagonal split in two)
    let conic = Mat3::from_cols(
        Vec3::new(s.conic.x, s.conic.y, 0.0),
        Vec3::new(s.conic.y, s.conic.z, 0.0),
        Vec3::new(0.0, 0.0, 0.0),
    );
    let gm = Mat3::from_cols(
        Vec3::new(d.conic.x, 0.5 * d.conic.y, 0.0),
        Vec3::new(0.5 * d.conic.y, d.conic.z, 0.0),
        Vec3::ZERO,
    );
    let gs2 = -(conic * gm * conic);
    let (ga, gb, gc) = (
        at(&gs2, 0, 0),
        at(&gs2, 0, 1) + at(&gs2, 1, 0),
        at(&gs2, 1, 1),
    );

    // Σ2 = J Σc Jᵀ + dilation: A = j0·Σc j0, B = j0·Σc j1, C = j1·Σc j1
    let cov_w = covariance_world(g, i);
    let cov_c = wmat * cov_w * wmat.transpose();
    let [j0, j1] = projection_jacobian(cam, p);
    let g_cov_c = outer(j0, j0) * ga + outer(j0, j1) * gb + outer(j1, j1) * gc;
    let dj0 = cov_c * j0 * (2.0 * ga) + cov_c * j1 * gb;
    let dj1 = cov_c * j0 * gb + cov_c * j1 * (2.0 * gc);
    // J's third column is −f·t/z with t = clamp(x/z): a clamped tangent is constant
    let (t, inside) = clamped_tangents(cam, p);
    let (ix, iy) = (inside[0] as u8 as f32, inside[1] as u8 as f32);
    grad_p.x += dj0.z * (-cam.fx / z2) * ix;
    grad_p.y += dj1.z * (-cam.fy / z2) * iy;
    grad_p.z += dj0.x * (-cam.fx / z2)
        + dj0.z * (cam.fx * t.x / z2 + ix * cam.fx * p.x / z3)
        + dj1.y * (-cam.fy / z2)
        + dj1.z * (cam.fy * t.y / z2 + iy * cam.fy * p.y / z3);
    out.means[i] += wmat.transpose() * grad_p;

    // Σc = W Σw Wᵀ; Σw = M Mᵀ with M = R S
    let g_cov_w = wmat.transpose() * g_cov_c * wmat;
    let r = rotation_matrix(g.rotations[i]);
    let scale = g.log_scales[i].exp();
    let m = r * Mat3::from_diagonal(scale);
    let g_m = (g_cov_w + g_cov_w.transpose()) * m;
    let rt_gm = r.transpose() * g_m;
    for k in 0..3 {
        out.log_scales[i][k] += at(&rt_gm, k, k) * scale[k];
    }
    let g_r = g_m * Mat3::from_diagonal(scale);
    let q = Quat::from_array(g.rotations[i]);
    let norm = q.length();
    let qn = q / norm;
    let (x, y, zq, wq) = (qn.x, qn.y, qn.z, qn.w);
    let gr = |a, b| at(&g_r, a, b);
    let dw = 2.0
        * (-zq * gr(0, 1) + y * gr(0, 2) + zq * gr(1, 0) - x * gr(1, 2) - y * gr(2, 0)
            + x * gr(2, 1));
    let dx = 2.0
        * (y * gr(0, 1) + zq * gr(0, 2) + y * gr(1, 0) - 2.0 * x * gr(1, 1) - wq * gr(1, 2)
            + zq * gr(2, 0)
            + wq * gr(2, 1)
            - 2.0 * x * gr(2, 2));
    let dy = 2.0
        * (-2.0 * y * gr(0, 0) + x * gr(0, 1) + wq * gr(0, 2) + x * gr(1, 0) + zq * gr(1, 2)
            - wq * gr(2, 0)
            + zq * gr(2, 1)
            - 2.0 * y * gr(2, 2));
    let dz = 2.0
        * (-2.0 * zq * gr(0, 0) - wq * gr(0, 1) + x * gr(0, 2) + wq * gr(1, 0)
            - 2.0 * zq * gr(1, 1)
            + y * gr(1, 2)
            + x * gr(2, 0)
            + y * gr(2, 1));
    let dqn = Quat::from_xyzw(dx, dy, dz, dw);
    // through the normalisation q / |q|
    let dq = (dqn - qn * qn.dot(dqn)) / norm;
    let o = &mut out.rotations[i];
    o[0] += dq.x;
    o[1] += dq.y;
    o[2] += dq.z;
    o[3] += dq.w;
}
