//! Adam with per-group learning rates (means, scales, rotations, opacity, colour).

use crate::gaussians::{Gaussians, Grads};
use glam::Vec3;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearningRates {
    pub means: f32,
    pub log_scales: f32,
    pub rotations: f32,
    pub opacity_logits: f32,
    pub sh_dc: f32,
    /// SH bands 1–3 (3DGS: the DC rate / 20).
    pub sh_rest: f32,
}

impl Default for LearningRates {
    /// 3DGS's rates, the means' for a scene scale of about 5 m.
    fn default() -> Self {
        LearningRates {
            means: 1.6e-4 * 5.0,
            log_scales: 2e-2,
            rotations: 1e-3,
            opacity_logits: 5e-2,
            sh_dc: 0.05,
            sh_rest: 0.05 / 20.0,
        }
    }
}

pub struct Adam {
    pub lr: LearningRates,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    m: Grads,
    v: Grads,
    step: i32,
}

/// One step's hyper-parameters: learning rate, betas, bias corrections, epsilon.
#[derive(Clone, Copy)]
struct Hyper {
    lr: f32,
    b1: f32,
    b2: f32,
    c1: f32,
    c2: f32,
    eps: f32,
}

impl Hyper {
    fn with_lr(self, lr: f32) -> Hyper {
        Hyper { lr, ..self }
    }

    fn scalar(&self, p: &mut f32, g: f32, m: &mut f32, v: &mut f32) {
        *m = *m * self.b1 + g * (1.0 - self.b1);
        *v = *v * self.b2 + g * g * (1.0 - self.b2);
        *p -= self.lr * (*m / self.c1) / ((*v / self.c2).sqrt() + self.eps);
    }

    fn vec3(&self, p: &mut [Vec3], g: &[Vec3], m: &mut [Vec3], v: &mut [Vec3]) {
        for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            for k in 0..3 {
                self.scalar(&mut p[k], g[k], &mut m[k], &mut v[k]);
            }
        }
    }
}

impl Adam {
    pub fn new(lr: LearningRates) -> Self {
        Adam {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-15,
            m: Grads::default(),
            v: Grads::default(),
            step: 0,
        }
    }

    /// Moments for newly added Gaussians start at zero.
    fn fit(&mut self, n: usize) {
        for s in [&mut self.m, &mut self.v] {
            s.means.resize(n, Vec3::ZERO);
            s.log_scales.resize(n, Vec3::ZERO);
            s.rotations.resize(n, [0.0; 4]);
            s.opacity_logits.resize(n, 0.0);
            s.sh_dc.resize(n, Vec3::ZERO);
            s.sh_rest.resize(n, [Vec3::ZERO; crate::sh::MAX_REST]);
        }
    }

    /// Drops the moments of removed Gaussians (same `keep` as [`Gaussians::retain`]).
    pub fn retain(&mut self, keep: &[bool]) {
        self.m.retain(keep);
        self.v.retain(keep);
    }

    /// Steps taken so far (0 for a fresh optimiser).
    pub fn steps(&self) -> i32 {
        self.step
    }

    /// Counts one step taken elsewhere (the GPU kernel) and returns its bias corrections
    /// `(1 − β1^t, 1 − β2^t)`.
    pub fn advance(&mut self) -> (f32, f32) {
        self.step += 1;
        (
            1.0 - self.beta1.powi(self.step),
            1.0 - self.beta2.powi(self.step),
        )
    }

    pub fn step(&mut self, g: &mut Gaussians, grads: &Grads) {
        let n = g.len();
        self.fit(n);
        self.step += 1;
        let hyper = Hyper {
            lr: 0.0,
            b1: self.beta1,
            b2: self.beta2,
            c1: 1.0 - self.beta1.powi(self.step),
            c2: 1.0 - self.beta2.powi(self.step),
            eps: self.eps,
        };
        let lr = self.lr;
        let (m, v) = (&mut self.m, &mut self.v);
        hyper
            .with_lr(lr.means)
            .vec3(&mut g.means, &grads.means, &mut m.means, &mut v.means);
        hyper.with_lr(lr.log_scales).vec3(
            &mut g.log_scales,
            &grads.log_scales,
            &mut m.log_scales,
            &mut v.log_scales,
        );
        hyper
            .with_lr(lr.sh_dc)
            .vec3(&mut g.sh_dc, &grads.sh_dc, &mut m.sh_dc, &mut v.sh_dc);
        let rest = g.sh_degree.rest();
        if rest > 0 {
            let h = hyper.with_lr(lr.sh_rest);
            for i in 0..n {
                h.vec3(
                    &mut g.sh_rest[i][..rest],
                    &grads.sh_rest[i][..rest],
                    &mut m.sh_rest[i][..rest],
                    &mut v.sh_rest[i][..rest],
                );
            }
        }
        let h = hyper.with_lr(lr.opacity_logits);
        for i in 0..n {
            h.scalar(
                &mut g.opacity_logits[i],
                grads.opacity_logits[i],
                &mut m.opacity_logits[i],
                &mut v.opacity_logits[i],
            );
        }
        let h = hyper.with_lr(lr.rotations);
        for i in 0..n {
            for k in 0..4 {
                h.scalar(
                    &mut g.rotations[i][k],
                    grads.rotations[i][k],
                    &mut m.rotations[i][k],
                    &mut v.rotations[i][k],
                );
            }
        }
    }
}
