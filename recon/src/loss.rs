//! The training loss, `L1 + 0.2·(1 − SSIM)` on colour plus an optional depth L1, with its
//! gradient with respect to the rendered colour and depth.
//!
//! SSIM uses an 11×11 Gaussian window (σ 1.5) with zero padding, per channel, averaged over
//! pixels and channels; its gradient is the adjoint of the same separable blur (the window is
//! symmetric), through the local means, second moments and cross moments.

use crate::cpu::{PixelGrads, Rendered, Threads};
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
/// Interior pixels take the window without bounds checks, the border skips what falls
/// outside; the terms are added in the same order everywhere, so the result does not
/// depend on which branch a pixel took.
pub fn blur(src: &[f32], w: usize, h: usize, tmp: &mut Vec<f32>, out: &mut Vec<f32>) {
    let k = kernel();
    let r = WINDOW / 2;
    tmp.resize(w * h, 0.0);
    out.resize(w * h, 0.0);
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        let dst = &mut tmp[y * w..(y + 1) * w];
        for (x, d) in dst.iter_mut().enumerate() {
            let mut s = 0.0;
            if x >= r && x + r < w {
                let win = &row[x - r..x + r + 1];
                for i in 0..WINDOW {
                    s += k[i] * win[i];
                }
            } else {
                for (i, kv) in k.iter().enumerate() {
                    let xx = x as isize + i as isize - r as isize;
                    if xx >= 0 && (xx as usize) < w {
                        s += kv * row[xx as usize];
                    }
                }
            }
            *d = s;
        }
    }
    // columns: a row of outputs at a time, accumulating the window's rows in order
    for y in 0..h {
        let dst = &mut out[y * w..(y + 1) * w];
        dst.fill(0.0);
        for (i, kv) in k.iter().enumerate() {
            let yy = y as isize + i as isize - r as isize;
            if yy < 0 || yy as usize >= h {
                continue;
            }
            let src_row = &tmp[yy as usize * w..(yy as usize + 1) * w];
            for (d, v) in dst.iter_mut().zip(src_row) {
                *d += kv * v;
            }
        }
    }
}

const C1: f32 = 0.01 * 0.01;
const C2: f32 = 0.03 * 0.03;

/// The buffers of one channel's SSIM and its gradient, kept between calls so the loss
/// allocates nothing once warm.
#[derive(Debug, Clone, Default)]
pub struct SsimScratch {
    tmp: Vec<f32>,
    products: Vec<f32>,
    mx: Vec<f32>,
    my: Vec<f32>,
    exx: Vec<f32>,
    eyy: Vec<f32>,
    exy: Vec<f32>,
    da: Vec<f32>,
    db: Vec<f32>,
    dc: Vec<f32>,
}

/// Mean SSIM of one channel; with `grad`, adds `scale · ∂SSIM/∂x` into it.
pub fn ssim_channel(
    x: &[f32],
    y: &[f32],
    w: usize,
    h: usize,
    grad: Option<(&mut [f32], f32)>,
) -> f32 {
    ssim_channel_with(x, y, w, h, grad, &mut SsimScratch::default())
}

/// [`ssim_channel`] in the buffers of `sc`.
pub fn ssim_channel_with(
    x: &[f32],
    y: &[f32],
    w: usize,
    h: usize,
    grad: Option<(&mut [f32], f32)>,
    sc: &mut SsimScratch,
) -> f32 {
    let n = w * h;
    let SsimScratch {
        tmp,
        products,
        mx,
        my,
        exx,
        eyy,
        exy,
        da,
        db,
        dc,
    } = sc;
    blur(x, w, h, tmp, mx);
    blur(y, w, h, tmp, my);
    products.clear();
    products.extend(x.iter().map(|v| v * v));
    blur(products, w, h, tmp, exx);
    products.clear();
    products.extend(y.iter().map(|v| v * v));
    blur(products, w, h, tmp, eyy);
    products.clear();
    products.extend(x.iter().zip(y).map(|(a, b)| a * b));
    blur(products, w, h, tmp, exy);
    let mut total = 0.0f64;
    for v in [&mut *da, &mut *db, &mut *dc] {
        v.clear();
        v.resize(n, 0.0);
    }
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
        // the blurred partials reuse the moments' buffers, no longer needed
        let (ba, bb, bc) = (mx, my, exx);
        blur(da, w, h, tmp, ba);
        blur(db, w, h, tmp, bb);
        blur(dc, w, h, tmp, bc);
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

/// The loss's buffers: one SSIM scratch per colour channel, and the threads the channels
/// are shared among.
#[derive(Debug, Clone, Default)]
pub struct LossScratch {
    channels: [ChannelScratch; 3],
    threads: Threads,
}

impl LossScratch {
    pub fn new(threads: Threads) -> Self {
        LossScratch {
            threads,
            ..Default::default()
        }
    }
}

/// One colour channel of the loss: the render's and the target's plane, the SSIM gradient
/// with respect to the render, and the SSIM's own buffers.
#[derive(Debug, Clone, Default)]
struct ChannelScratch {
    x: Vec<f32>,
    y: Vec<f32>,
    grad: Vec<f32>,
    ssim: SsimScratch,
    /// The channel's SSIM.
    value: f32,
}

/// The loss of a render against a target, and `∂loss/∂(colour, depth)` into `grads`.
pub fn loss(
    rendered: &Rendered,
    target: &[Vec3],
    target_depth: Option<&[f32]>,
    config: &LossConfig,
    grads: &mut PixelGrads,
) -> LossValue {
    loss_with(
        rendered,
        target,
        target_depth,
        config,
        &mut LossScratch::default(),
        grads,
    )
}

/// [`loss`] in the buffers of `scratch`: no allocation once warm, the three channels' SSIM
/// shared among the scratch's threads. The same value and gradients as [`loss`] (each
/// channel's sums run in the same order; the channels are added in channel order).
pub fn loss_with(
    rendered: &Rendered,
    target: &[Vec3],
    target_depth: Option<&[f32]>,
    config: &LossConfig,
    scratch: &mut LossScratch,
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
    let channel = |(c, sc): (usize, &mut ChannelScratch)| {
        sc.x.clear();
        sc.x.extend(rendered.colour.iter().map(|v| v[c]));
        sc.y.clear();
        sc.y.extend(target.iter().map(|v| v[c]));
        sc.grad.clear();
        sc.grad.resize(n, 0.0);
        // loss term λ·(1 − mean over channels): ∂/∂x = −λ/3 · ∂SSIM_c/∂x
        sc.value = ssim_channel_with(
            &sc.x,
            &sc.y,
            w,
            h,
            Some((&mut sc.grad, -config.ssim_weight / 3.0)),
            &mut sc.ssim,
        );
    };
    scratch
        .threads
        .each(scratch.channels.iter_mut().enumerate(), channel);
    let values = scratch.channels.each_ref().map(|sc| sc.value);
    let mut ssim = 0.0;
    for (c, v) in values.iter().enumerate() {
        ssim += v / 3.0;
        for (gc, gi) in grads.colour.iter_mut().zip(&scratch.channels[c].grad) {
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

    /// The blur as first written: every tap bounds-checked, one output at a time, a pass
    /// along x and then one along y.
    fn naive_blur(src: &[f32], w: usize, h: usize) -> Vec<f32> {
        let k = kernel();
        let r = (WINDOW / 2) as isize;
        let pass = |src: &[f32], along_x: bool| -> Vec<f32> {
            (0..w * h)
                .map(|i| {
                    let (x, y) = (i % w, i / w);
                    let (at, len) = if along_x { (x, w) } else { (y, h) };
                    k.iter().enumerate().fold(0.0, |s, (j, kv)| {
                        let p = at as isize + j as isize - r;
                        if p < 0 || p as usize >= len {
                            return s;
                        }
                        let p = p as usize;
                        s + kv
                            * if along_x {
                                src[y * w + p]
                            } else {
                                src[p * w + x]
                            }
                    })
                })
                .collect()
        };
        pass(&pass(src, true), false)
    }

    #[test]
    fn the_blur_equals_the_naive_one_to_the_bit_through_reused_buffers() {
        let (mut tmp, mut out) = (Vec::new(), Vec::new());
        for (w, h) in [(37, 29), (8, 5), (64, 64), (11, 30)] {
            let src: Vec<f32> = (0..w * h)
                .map(|i| ((i * 7919) % 101) as f32 / 101.0)
                .collect();
            blur(&src, w, h, &mut tmp, &mut out);
            assert_eq!(out, naive_blur(&src, w, h), "{w}×{h}");
        }
    }

    #[test]
    fn the_threaded_loss_with_reused_buffers_equals_a_fresh_one() {
        let (w, h) = (40u32, 24u32);
        let n = (w * h) as usize;
        let colour: Vec<Vec3> = (0..n)
            .map(|i| Vec3::new((i % 13) as f32 / 13.0, (i % 7) as f32 / 7.0, 0.4))
            .collect();
        let target: Vec<Vec3> = (0..n)
            .map(|i| Vec3::new((i % 5) as f32 / 5.0, 0.3, (i % 11) as f32 / 11.0))
            .collect();
        let rendered = Rendered {
            width: w,
            height: h,
            colour,
            depth: vec![1.0; n],
            ..Rendered::default()
        };
        let depth: Vec<f32> = (0..n).map(|i| if i % 3 == 0 { 0.0 } else { 1.5 }).collect();
        let config = LossConfig::default();
        let mut fresh = PixelGrads::default();
        let want = loss(&rendered, &target, Some(&depth), &config, &mut fresh);
        let mut scratch = LossScratch::default();
        let mut grads = PixelGrads::default();
        for _ in 0..2 {
            let got = loss_with(
                &rendered,
                &target,
                Some(&depth),
                &config,
                &mut scratch,
                &mut grads,
            );
            assert_eq!(got, want);
            assert_eq!(grads.colour, fresh.colour);
            assert_eq!(grads.depth, fresh.depth);
        }
        assert!(want.ssim < 0.9 && want.l1 > 0.1);
    }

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
