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
    /// 3DGS's rates for the means (1.6e-4, our scenes' scale ~1) and log-scales (5e-3), its
    /// colour rate ×4 (1e-2, which also holds the short evaluation budgets): the winners on
    /// the dense 128² capture of `vantage bench mapper-quality` (recon/README.md).
    fn default() -> Self {
        LearningRates {
            means: 1.6e-4,
            log_scales: 5e-3,
            rotations: 1e-3,
            opacity_logits: 5e-2,
            sh_dc: 1e-2,
            sh_rest: 1e-2 / 20.0,
        }
    }
}

impl LearningRates {
    /// For keyframes without depth: the means at 3DGS's rate for a 5 m scene (8e-4, five
    /// times the default), since their seeds start at random depths 1–5 m.
    pub fn without_depth() -> Self {
        LearningRates {
            means: 1.6e-4 * 5.0,
            ..LearningRates::default()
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

    /// One step over every Gaussian.
    pub fn step(&mut self, g: &mut Gaussians, grads: &Grads) {
        self.step_where(g, grads, None);
    }

    /// One step over the Gaussians `visible` marks (gsplat's `visible_adam`): one that this
    /// view did not see keeps its parameters *and* its moments, so it does not drift on the
    /// momentum of earlier views. `None` steps them all.
    pub fn step_where(&mut self, g: &mut Gaussians, grads: &Grads, visible: Option<&[bool]>) {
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
        let rest = g.sh_degree.rest();
        let (hm, hs, hdc, hrest, ho, hr) = (
            hyper.with_lr(lr.means),
            hyper.with_lr(lr.log_scales),
            hyper.with_lr(lr.sh_dc),
            hyper.with_lr(lr.sh_rest),
            hyper.with_lr(lr.opacity_logits),
            hyper.with_lr(lr.rotations),
        );
        for i in 0..n {
            if visible.is_some_and(|vis| !vis.get(i).copied().unwrap_or(false)) {
                continue;
            }
            let r = i..i + 1;
            hm.vec3(
                &mut g.means[r.clone()],
                &grads.means[r.clone()],
                &mut m.means[r.clone()],
                &mut v.means[r.clone()],
            );
            hs.vec3(
                &mut g.log_scales[r.clone()],
                &grads.log_scales[r.clone()],
                &mut m.log_scales[r.clone()],
                &mut v.log_scales[r.clone()],
            );
            hdc.vec3(
                &mut g.sh_dc[r.clone()],
                &grads.sh_dc[r.clone()],
                &mut m.sh_dc[r.clone()],
                &mut v.sh_dc[r],
            );
            if rest > 0 {
                hrest.vec3(
                    &mut g.sh_rest[i][..rest],
                    &grads.sh_rest[i][..rest],
                    &mut m.sh_rest[i][..rest],
                    &mut v.sh_rest[i][..rest],
                );
            }
            ho.scalar(
                &mut g.opacity_logits[i],
                grads.opacity_logits[i],
                &mut m.opacity_logits[i],
                &mut v.opacity_logits[i],
            );
            for k in 0..4 {
                hr.scalar(
                    &mut g.rotations[i][k],
                    grads.rotations[i][k],
                    &mut m.rotations[i][k],
                    &mut v.rotations[i][k],
                );
            }
        }
    }
}

#[cfg(test)]
mod visible_tests {
    use super::*;
    use crate::gaussians::Splat;

    #[test]
    fn an_unseen_gaussian_keeps_its_parameters_and_moments() {
        let mut g = Gaussians::with_capacity(2);
        for x in [0.0, 1.0] {
            g.push(Splat {
                mean: Vec3::new(x, 0.0, 3.0),
                scale: Vec3::splat(0.1),
                rotation: glam::Quat::IDENTITY,
                opacity: 0.5,
                colour: Vec3::splat(0.5),
            });
        }
        let mut grads = Grads::zeros(2);
        grads.means[0] = Vec3::ONE;
        grads.means[1] = Vec3::ONE;
        let mut all = Adam::new(LearningRates::default());
        let mut masked = Adam::new(LearningRates::default());
        let (mut ga, mut gm) = (g.clone(), g.clone());
        all.step(&mut ga, &grads);
        masked.step_where(&mut gm, &grads, Some(&[true, true]));
        assert_eq!(ga.means, gm.means, "all visible is a plain step");
        // the second Gaussian leaves the view: a plain step keeps moving it on momentum
        grads.means[1] = Vec3::ZERO;
        let before = gm.means[1];
        all.step(&mut ga, &grads);
        masked.step_where(&mut gm, &grads, Some(&[true, false]));
        assert_eq!(gm.means[1], before, "unseen: not moved");
        assert_ne!(ga.means[1], before, "a plain step drifts it");
        assert_eq!(gm.means[0], ga.means[0], "the seen one steps alike");
        assert_eq!(
            masked.m.means[1],
            all.m.means[1] / 0.9,
            "its moment did not decay"
        );
    }
}
