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
        for (c, h, w) in arch.conv_dims() {
            acts.push(vec![0f32; c * h * w]);
        }
        Ok(Inference {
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
            conv3x3_s2(
                &before[i],
                &mut after[0],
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
        let base = 2 * n_conv;
        dense(
            &self.joined,
            &mut self.hidden,
            &self.params[base],
            &self.params[base + 1],
            true,
        );
        let mut logits = [0f32; ACTIONS];
        dense(
            &self.hidden,
            &mut logits,
            &self.params[base + 2],
            &self.params[base + 3],
            false,
        );
        let mut value = [0f32; 1];
        dense(
            &self.hidden,
            &mut value,
            &self.params[base + 4],
            &self.params[base + 5],
            false,
        );
        Decision {
            logits,
            value: value[0],
        }
    }
}

/// 3×3, stride 2, padding 1, then ReLU. `input`: `[cin, h, w]`, `weight`: `[cout, cin, 3, 3]`.
fn conv3x3_s2(
    input: &[f32],
    out: &mut [f32],
    (cin, h, w): (usize, usize, usize),
    cout: usize,
    weight: &[f32],
    bias: &[f32],
) {
    let (oh, ow) = (conv_out(h), conv_out(w));
    for oc in 0..cout {
        let plane = &mut out[oc * oh * ow..(oc + 1) * oh * ow];
        plane.fill(bias[oc]);
        for ic in 0..cin {
            let src = &input[ic * h * w..(ic + 1) * h * w];
            let k = &weight[(oc * cin + ic) * 9..(oc * cin + ic) * 9 + 9];
            for oy in 0..oh {
                for ky in 0..3 {
                    let y = (2 * oy + ky) as isize - 1;
                    if y < 0 || y >= h as isize {
                        continue;
                    }
                    let row = &src[y as usize * w..(y as usize + 1) * w];
                    let dst = &mut plane[oy * ow..(oy + 1) * ow];
                    for (ox, d) in dst.iter_mut().enumerate() {
                        let mut acc = 0.0;
                        for kx in 0..3 {
                            let x = (2 * ox + kx) as isize - 1;
                            if x >= 0 && x < w as isize {
                                acc += k[ky * 3 + kx] * row[x as usize];
                            }
                        }
                        *d += acc;
                    }
                }
            }
        }
        for v in plane.iter_mut() {
            *v = v.max(0.0);
        }
    }
}

/// `out = W·x + b` (W row-major `[out, in]`), optionally ReLU.
fn dense(x: &[f32], out: &mut [f32], weight: &[f32], bias: &[f32], relu: bool) {
    let n = x.len();
    for (o, y) in out.iter_mut().enumerate() {
        let row = &weight[o * n..(o + 1) * n];
        let mut acc = bias[o];
        for (a, b) in row.iter().zip(x) {
            acc += a * b;
        }
        *y = if relu { acc.max(0.0) } else { acc };
    }
}
