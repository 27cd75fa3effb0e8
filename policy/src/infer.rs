//! The allocation-free forward the onboard loop runs: the same architecture and weights as
//! [`crate::ActorCritic`] in plain loops over buffers sized once. A test keeps its logits
//! equal to candle's.

use crate::arch::conv_out;
use crate::{Arch, PolicyError, Result, ACTIONS, FEATURES};

pub struct Inference {
    pub arch: Arch,
    /// Parameters in [`Arch::params`] order, flattened.
    params: Vec<Vec<f32>>,
    /// Activations: input, then one buffer per convolution.
    acts: Vec<Vec<f32>>,
    /// The largest convolution's unfolded input (`cin·9 × oh·ow`).
    cols: Vec<f32>,
    joined: Vec<f32>,
    hidden: Vec<f32>,
}

/// What one forward gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    pub logits: [f32; ACTIONS],
    pub value: f32,
}

impl Decision {
    /// log π(a) for every action.
    pub fn log_probs(&self) -> [f32; ACTIONS] {
        let m = self
            .logits
            .iter()
            .cloned()
            .fold(f32::NEG_INFINITY, f32::max);
        let lse = m + self.logits.iter().map(|l| (l - m).exp()).sum::<f32>().ln();
        self.logits.map(|l| l - lse)
    }

    pub fn greedy(&self) -> usize {
        let mut best = 0;
        for a in 1..ACTIONS {
            if self.logits[a] > self.logits[best] {
                best = a;
            }
        }
        best
    }

    /// Samples with `u` uniform in [0, 1).
    pub fn sample(&self, u: f32) -> usize {
        let lp = self.log_probs();
        let mut acc = 0.0;
        for (a, l) in lp.iter().enumerate() {
            acc += l.exp();
            if u < acc {
                return a;
            }
        }
        ACTIONS - 1
    }
}

impl Inference {
    pub fn new(arch: Arch, params: Vec<Vec<f32>>) -> Result<Self> {
        arch.validate()?;
        let shapes = arch.params();
        if shapes.len() != params.len() {
            return Err(PolicyError::Arch(format!(
                "{} parameter tensors for an architecture of {}",
                params.len(),
                shapes.len()
            )));
        }
        for (s, p) in shapes.iter().zip(&params) {
            let n: usize = s.shape.iter().product();
            if n != p.len() {
                return Err(PolicyError::Arch(format!(
                    "{} has {} values, the architecture wants {:?}",
                    s.name,
                    p.len(),
                    s.shape
                )));
            }
        }
        let mut acts = vec![vec![0f32; arch.obs.len()]];
        let mut cols = 0;
        let mut cin = arch.obs.channels();
        for (c, h, w) in arch.conv_dims() {
            acts.push(vec![0f32; c * h * w]);
            cols = cols.max(cin * 9 * h * w);
            cin = c;
        }
        Ok(Inference {
            cols: vec![0f32; cols],
            joined: vec![0f32; arch.flat() + FEATURES],
            hidden: vec![0f32; arch.hidden],
            arch,
            params,
            acts,
        })
    }

    /// Replaces the weights (same architecture) without reallocating.
    pub fn set_params(&mut self, params: &[Vec<f32>]) -> Result<()> {
        if params.len() != self.params.len()
            || params
                .iter()
                .zip(&self.params)
                .any(|(a, b)| a.len() != b.len())
        {
            return Err(PolicyError::Arch(
                "parameters of another architecture".into(),
            ));
        }
        for (dst, src) in self.params.iter_mut().zip(params) {
            dst.copy_from_slice(src);
        }
        Ok(())
    }

    /// The input buffer (`arch.obs.len()` values) to encode a frame into.
    pub fn input_mut(&mut self) -> &mut [f32] {
        &mut self.acts[0]
    }

    pub fn input(&self) -> &[f32] {
        &self.acts[0]
    }

    /// Runs the network on the current input and `features`.
    pub fn forward(&mut self, features: &[f32; FEATURES]) -> Decision {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked above)
            return unsafe { self.forward_avx2(features) };
        }
        self.forward_portable::<false>(features)
    }

    /// The same code compiled for AVX2 (eight lanes; no fused multiply-add, so both builds
    /// give the same bits).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn forward_avx2(&mut self, features: &[f32; FEATURES]) -> Decision {
        self.forward_portable::<true>(features)
    }

    /// `AVX2`: the caller has checked that the CPU has AVX2 (the convolutions then use it).
    #[inline(always)]
    fn forward_portable<const AVX2: bool>(&mut self, features: &[f32; FEATURES]) -> Decision {
        let n_conv = self.arch.conv_channels.len();
        let (mut cin, mut h, mut w) = (
            self.arch.obs.channels(),
            self.arch.obs.height as usize,
            self.arch.obs.width as usize,
        );
        for i in 0..n_conv {
            let cout = self.arch.conv_channels[i];
            let (oh, ow) = (conv_out(h), conv_out(w));
            let (before, after) = self.acts.split_at_mut(i + 1);
            conv3x3_s2::<AVX2>(
                &before[i],
                &mut after[0],
                &mut self.cols,
                (cin, h, w),
                cout,
                &self.params[2 * i],
                &self.params[2 * i + 1],
            );
            (cin, h, w) = (cout, oh, ow);
        }
        let flat = &self.acts[n_conv];
        self.joined[..flat.len()].copy_from_slice(flat);
        self.joined[flat.len()..].copy_from_slice(features);
        // the dense layers after the convolutions: weights and bias of layer k
        let params = &self.params;
        let layer = |k: usize| {
            let at = 2 * (n_conv + k);
            (params[at].as_slice(), params[at + 1].as_slice())
        };
        let (mut logits, mut value) = ([0f32; ACTIONS], [0f32; 1]);
        dense(&self.joined, &mut self.hidden, layer(0), true);
        dense(&self.hidden, &mut logits, layer(1), false);
        dense(&self.hidden, &mut value, layer(2), false);
        Decision {
            logits,
            value: value[0],
        }
    }
}

/// 3×3, stride 2, padding 1, then ReLU. `input`: `[cin, h, w]`, `weight`: `[cout, cin, 3, 3]`.
/// The input is unfolded once into `cols` (`[cin·9, oh·ow]`, zeros where the window leaves
/// the image), so each output channel is a sum of whole contiguous rows: one multiply-add per
/// weight over `oh·ow` outputs, which vectorises.
#[inline(always)]
fn conv3x3_s2<const AVX2: bool>(
    input: &[f32],
    out: &mut [f32],
    cols: &mut [f32],
    (cin, h, w): (usize, usize, usize),
    cout: usize,
    weight: &[f32],
    bias: &[f32],
) {
    let (oh, ow) = (conv_out(h), conv_out(w));
    let p = oh * ow;
    let k = cin * 9;
    let cols = &mut cols[..k * p];
    for ic in 0..cin {
        let src = &input[ic * h * w..(ic + 1) * h * w];
        for ky in 0..3 {
            for kx in 0..3 {
                let row = &mut cols[((ic * 9) + ky * 3 + kx) * p..][..p];
                for oy in 0..oh {
                    let y = (2 * oy + ky) as isize - 1;
                    let dst = &mut row[oy * ow..(oy + 1) * ow];
                    if y < 0 || y >= h as isize {
                        dst.fill(0.0);
                        continue;
                    }
                    let line = &src[y as usize * w..(y as usize + 1) * w];
                    for (ox, d) in dst.iter_mut().enumerate() {
                        let x = (2 * ox + kx) as isize - 1;
                        *d = if x >= 0 && x < w as isize {
                            line[x as usize]
                        } else {
                            0.0
                        };
                    }
                }
            }
        }
    }
    // four output channels at a time: each unfolded row is read once for four of them
    let out = &mut out[..cout * p];
    let mut oc = 0;
    for planes in out.chunks_mut(4 * p) {
        let n = planes.len() / p;
        if n == 4 {
            let (a, rest) = planes.split_at_mut(p);
            let (b, rest) = rest.split_at_mut(p);
            let (c, d) = rest.split_at_mut(p);
            a.fill(bias[oc]);
            b.fill(bias[oc + 1]);
            c.fill(bias[oc + 2]);
            d.fill(bias[oc + 3]);
            let wa = &weight[oc * k..(oc + 1) * k];
            let wb = &weight[(oc + 1) * k..(oc + 2) * k];
            let wc = &weight[(oc + 2) * k..(oc + 3) * k];
            let wd = &weight[(oc + 3) * k..(oc + 4) * k];
            for j in 0..k {
                let w4 = [wa[j], wb[j], wc[j], wd[j]];
                axpy4::<AVX2>(
                    [&mut *a, &mut *b, &mut *c, &mut *d],
                    &cols[j * p..(j + 1) * p],
                    w4,
                );
            }
        } else {
            for (q, plane) in planes.chunks_mut(p).enumerate() {
                plane.fill(bias[oc + q]);
                for (j, &wj) in weight[(oc + q) * k..(oc + q + 1) * k].iter().enumerate() {
                    for (o, &c) in plane.iter_mut().zip(&cols[j * p..(j + 1) * p]) {
                        *o += wj * c;
                    }
                }
            }
        }
        oc += n;
    }
    for v in out.iter_mut() {
        *v = v.max(0.0);
    }
}

/// `out[q] += w[q] · col` for four rows at once (each `col` value loaded once), eight lanes at
/// a time with `AVX2` (which [`Inference::forward`] has checked once, rather than every call;
/// multiply, then add: the same bits as the scalar tail).
#[inline(always)]
fn axpy4<const AVX2: bool>(out: [&mut [f32]; 4], col: &[f32], w: [f32; 4]) {
    let [a, b, c, d] = out;
    let n = col
        .len()
        .min(a.len())
        .min(b.len())
        .min(c.len())
        .min(d.len());
    let mut i = 0;
    #[cfg(target_arch = "x86_64")]
    if AVX2 {
        use std::arch::x86_64::*;
        // SAFETY: AVX2 is present (the caller checked); every access is below n, within all
        // five slices
        unsafe {
            let (ka, kb, kc, kd) = (
                _mm256_set1_ps(w[0]),
                _mm256_set1_ps(w[1]),
                _mm256_set1_ps(w[2]),
                _mm256_set1_ps(w[3]),
            );
            while i + 8 <= n {
                let v = _mm256_loadu_ps(col.as_ptr().add(i));
                for (row, k) in [
                    (a.as_mut_ptr(), ka),
                    (b.as_mut_ptr(), kb),
                    (c.as_mut_ptr(), kc),
                    (d.as_mut_ptr(), kd),
                ] {
                    let o = _mm256_loadu_ps(row.add(i));
                    _mm256_storeu_ps(row.add(i), _mm256_add_ps(o, _mm256_mul_ps(k, v)));
                }
                i += 8;
            }
        }
    }
    while i < n {
        let v = col[i];
        a[i] += w[0] * v;
        b[i] += w[1] * v;
        c[i] += w[2] * v;
        d[i] += w[3] * v;
        i += 1;
    }
}

/// `out = W·x + b` (W row-major `[out, in]`), optionally ReLU. Eight partial sums per row, so
/// the dot product vectorises (a single running sum would pin the order of every addition).
#[inline(always)]
fn dense(x: &[f32], out: &mut [f32], (weight, bias): (&[f32], &[f32]), relu: bool) {
    const LANES: usize = 8;
    let n = x.len();
    let (xs, xt) = x.split_at(n - n % LANES);
    for (o, y) in out.iter_mut().enumerate() {
        let row = &weight[o * n..(o + 1) * n];
        let (rs, rt) = row.split_at(n - n % LANES);
        let mut lanes = [0f32; LANES];
        for (a, b) in rs.chunks_exact(LANES).zip(xs.chunks_exact(LANES)) {
            for l in 0..LANES {
                lanes[l] += a[l] * b[l];
            }
        }
        let mut acc = bias[o] + lanes.iter().sum::<f32>();
        for (a, b) in rt.iter().zip(xt) {
            acc += a * b;
        }
        *y = if relu { acc.max(0.0) } else { acc };
    }
}
