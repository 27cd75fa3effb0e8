//! The training loss, `L1 + 0.2·(1 − SSIM)` on colour plus an optional depth L1, with its
//! gradient with respect to the rendered colour and depth.
//!
//! SSIM uses an 11×11 Gaussian window (σ 1.5) with zero padding, per channel, averaged over
//! pixels and channels; its gradient is the adjoint of the same separable blur (the window is
//! symmetric), through the local means, second moments and cross moments.

use crate::cpu::{PixelGrads, Rendered};
use glam::Vec3;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossConfig {
    pub ssim_weight: f32,
    /// Weight of the depth L1 (metres), where the observed depth is valid.
    pub depth_weight: f32,
}

impl Default for LossConfig {
    fn default() -> Self {
        LossConfig {
            ssim_weight: 0.2,
            depth_weight: 0.1,
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossValue {
    pub total: f32,
    pub l1: f32,
    pub ssim: f32,
    pub depth_l1: f32,
}

const WINDOW: usize = 11;
const SIGMA: f32 = 1.5;

fn kernel() -> [f32; WINDOW] {
    let mut k = [0.0f32; WINDOW];
    let c = (WINDOW / 2) as f32;
    for (i, v) in k.iter_mut().enumerate() {
        let d = i as f32 - c;
        *v = (-d * d / (2.0 * SIGMA * SIGMA)).exp();
    }
    let s: f32 = k.iter().sum();
    k.map(|v| v / s)
}

/// Separable Gaussian blur with zero padding (its own adjoint: the kernel is symmetric).
pub fn blur(src: &[f32], w: usize, h: usize, tmp: &mut Vec<f32>, out: &mut Vec<f32>) {
    let k = kernel();
    let r = (WINDOW / 2) as isize;
    tmp.clear();
    tmp.resize(w * h, 0.0);
    out.clear();
    out.resize(w * h, 0.0);
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let xx = x as isize + i as isize - r;
                if xx >= 0 && (xx as usize) < w {
                    s += kv * src[y * w + xx as usize];
                }
            }
            tmp[y * w + x] = s;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let yy = y as isize + i as isize - r;
                if yy >= 0 && (yy as usize) < h {
                    s += kv * tmp[yy as usize * w + x];
                }
            }
            out[y * w + x] = s;
        }
    }
}

const C1: f32 = 0.01 * 0.01;
const C2: f32 = 0.03 * 0.03;

/// Mean SSIM of one channel; with `grad`, adds `scale · ∂SSIM/∂x` into it.
pub fn ssim_channel(
    x: &[f32],
    y: &[f32],
    w: usize,
    h: usize,
    grad: Option<(&mut [f32], f32)>,
) -> f32 {
    let n = w * h;
    let mut tmp = Vec::new();
    let (mut mx, mut my, mut exx, mut eyy, mut exy) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    blur(x, w, h, &mut tmp, &mut mx);
    blur(y, w, h, &mut tmp, &mut my);
    let xx: Vec<f32> = x.iter().map(|v| v * v).collect();
    let yy: Vec<f32> = y.iter().map(|v| v * v).collect();
    let xy: Vec<f32> = x.iter().zip(y).map(|(a, b)| a * b).collect();
    blur(&xx, w, h, &mut tmp, &mut exx);
    blur(&yy, w, h, &mut tmp, &mut eyy);
    blur(&xy, w, h, &mut tmp, &mut exy);
    let mut total = 0.0f64;
    let (mut da, mut db, mut dc) = (vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]);
    for i in 0..n {
        let (ux, uy) = (mx[i], my[i]);
        let sx = exx[i] - ux * ux;
        let sy = eyy[i] - uy * uy;
        let sxy = exy[i] - ux * uy;
        let a1 = 2.0 * ux * uy + C1;
        let a2 = 2.0 * sxy + C2;
        let b1 = ux * ux + uy * uy + C1;
        let b2 = sx + sy + C2;
        let s = a1 * a2 / (b1 * b2);
        total += s as f64;
        // partials with σx², σxy as functions of (μx, E[x²], E[xy])
        let ds_dux = 2.0 * uy * a2 / (b1 * b2) - 2.0 * ux * s / b1;
        let ds_dsx = -s / b2;
        let ds_dsxy = 2.0 * a1 / (b1 * b2);
        da[i] = ds_dux - 2.0 * ux * ds_dsx - uy * ds_dsxy;
        db[i] = ds_dsx;
        dc[i] = ds_dsxy;
    }
    if let Some((g, scale)) = grad {
        let (mut ba, mut bb, mut bc) = (Vec::new(), Vec::new(), Vec::new());
        blur(&da, w, h, &mut tmp, &mut ba);
        blur(&db, w, h, &mut tmp, &mut bb);
        blur(&dc, w, h, &mut tmp, &mut bc);
        for i in 0..n {
            g[i] += scale * (ba[i] + 2.0 * x[i] * bb[i] + y[i] * bc[i]) / n as f32;
        }
    }
    (total / n as f64) as f32
}

/// Mean SSIM of two RGB images (values in [0, 1]), 11×11 Gaussian window, σ 1.5.
pub fn ssim_rgb(a: &[Vec3], b: &[Vec3], w: usize, h: usize) -> f32 {
    (0..3)
        .map(|c| {
            let x: Vec<f32> = a.iter().map(|v| v[c]).collect();
            let y: Vec<f32> = b.iter().map(|v| v[c]).collect();
            ssim_channel(&x, &y, w, h, None)
        })
        .sum::<f32>()
        / 3.0
}

/// The loss of a render against a target, and `∂loss/∂(colour, depth)` into `grads`.
pub fn loss(
    rendered: &Rendered,
    target: &[Vec3],
    target_depth: Option<&[f32]>,
    config: &LossConfig,
    grads: &mut PixelGrads,
) -> LossValue {
    let (w, h) = (rendered.width as usize, rendered.height as usize);
    let n = w * h;
    grads.colour.clear();
    grads.colour.resize(n, Vec3::ZERO);
    grads.depth.clear();
    grads.depth.resize(n, 0.0);
    let mut l1 = 0.0f64;
    for ((r, t), g) in rendered
        .colour
        .iter()
        .zip(target)
        .zip(grads.colour.iter_mut())
    {
        let d = *r - *t;
        l1 += d.abs().element_sum() as f64;
        *g += d.signum() / (3 * n) as f32;
    }
    let l1 = (l1 / (3 * n) as f64) as f32;
    let mut ssim = 0.0;
    for c in 0..3 {
        let x: Vec<f32> = rendered.colour.iter().map(|v| v[c]).collect();
        let y: Vec<f32> = target.iter().map(|v| v[c]).collect();
        let mut g = vec![0.0f32; n];
        // loss term λ·(1 − mean over channels): ∂/∂x = −λ/3 · ∂SSIM_c/∂x
        ssim += ssim_channel(&x, &y, w, h, Some((&mut g, -config.ssim_weight / 3.0))) / 3.0;
        for (gc, gi) in grads.colour.iter_mut().zip(&g) {
            gc[c] += gi;
        }
    }
    let mut depth_l1 = 0.0;
    if let (Some(td), true) = (target_depth, config.depth_weight > 0.0) {
        let valid = td.iter().filter(|d| **d > 0.0).count().max(1);
        let mut s = 0.0f64;
        for ((t, r), g) in td.iter().zip(&rendered.depth).zip(grads.depth.iter_mut()) {
            if *t > 0.0 {
                let d = r - t;
                s += d.abs() as f64;
                *g = config.depth_weight * d.signum() / valid as f32;
            }
        }
        depth_l1 = (s / valid as f64) as f32;
    }
    LossValue {
        total: l1 + config.ssim_weight * (1.0 - ssim) + config.depth_weight * depth_l1,
        l1,
        ssim,
        depth_l1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ssim_gradient_matches_finite_differences() {
        let (w, h) = (12, 10);
        let x: Vec<f32> = (0..w * h)
            .map(|i| ((i * 37 % 23) as f32 / 23.0) * 0.8 + 0.1)
            .collect();
        let y: Vec<f32> = (0..w * h)
            .map(|i| ((i * 11 % 17) as f32 / 17.0) * 0.7 + 0.2)
            .collect();
        let mut g = vec![0.0f32; w * h];
        ssim_channel(&x, &y, w, h, Some((&mut g, 1.0)));
        let hstep = 1e-3;
        for i in [0, 5, 17, 60, 119] {
            let (mut p, mut m) = (x.clone(), x.clone());
            p[i] += hstep;
            m[i] -= hstep;
            let fd = (ssim_channel(&p, &y, w, h, None) - ssim_channel(&m, &y, w, h, None))
                / (2.0 * hstep);
            assert!(
                (fd - g[i]).abs() <= 2e-3 * g[i].abs().max(1e-2) + 2e-5,
                "pixel {i}: fd {fd}, analytic {}",
                g[i]
            );
        }
        assert!((ssim_channel(&x, &x, w, h, None) - 1.0).abs() < 1e-5);
    }
}
