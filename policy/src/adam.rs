//! Adam (as PyTorch's, `eps` outside the square root) over the network's `Var`s, with a
//! global gradient-norm clip; its moments are saved beside checkpoints so a resumed run
//! continues exactly.

use crate::{PolicyError, Result};
use candle_core::{backprop::GradStore, Device, Tensor, Var};
use std::collections::HashMap;
use std::path::Path;

pub struct Adam {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub step: u64,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

impl Adam {
    pub fn new(vars: &[Var], eps: f64) -> Result<Self> {
        let zeros = vars
            .iter()
            .map(|v| v.as_tensor().zeros_like())
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Adam {
            beta1: 0.9,
            beta2: 0.999,
            eps,
            step: 0,
            m: zeros.clone(),
            v: zeros,
        })
    }

    /// Gradients of every var (zeros for a var the loss does not reach), detached: candle
    /// leaves a var's gradient tracking the ops that made it (a weight's gradient refers to
    /// the minibatch's activations), and moments built from it would keep every minibatch's
    /// graph alive — training grew by about 0.5 MB a decision until the machine ran out.
    pub fn gradients(vars: &[Var], grads: &GradStore) -> Result<Vec<Tensor>> {
        vars.iter()
            .map(|v| match grads.get(v.as_tensor()) {
                Some(g) => Ok(g.detach()),
                None => Ok(v.as_tensor().zeros_like()?),
            })
            .collect()
    }

    /// Scales `grads` so their global L2 norm is at most `max_norm`; returns the norm before.
    pub fn clip_global_norm(grads: &mut [Tensor], max_norm: f64) -> Result<f64> {
        let mut sq = 0f64;
        for g in grads.iter() {
            sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
        }
        let norm = sq.sqrt();
        if max_norm > 0.0 && norm > max_norm {
            let k = max_norm / (norm + 1e-6);
            for g in grads.iter_mut() {
                *g = g.affine(k, 0.0)?;
            }
        }
        Ok(norm)
    }

    pub fn apply(&mut self, vars: &[Var], grads: &[Tensor], lr: f64) -> Result<()> {
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        for (i, (var, g)) in vars.iter().zip(grads).enumerate() {
            let m = (self.m[i].affine(self.beta1, 0.0)? + g.affine(1.0 - self.beta1, 0.0)?)?;
            let v =
                (self.v[i].affine(self.beta2, 0.0)? + g.sqr()?.affine(1.0 - self.beta2, 0.0)?)?;
            let denom = v.affine(1.0 / bc2, 0.0)?.sqrt()?.affine(1.0, self.eps)?;
            let update = m.affine(lr / bc1, 0.0)?.div(&denom)?;
            var.set(&var.as_tensor().sub(&update)?)?;
            // the moments are state, not a graph (whatever the caller's gradients track)
            self.m[i] = m.detach();
            self.v[i] = v.detach();
        }
        Ok(())
    }

    /// Writes the moments (`m.<name>`, `v.<name>`) to a safetensors file, atomically.
    pub fn save(&self, names: &[String], path: &Path) -> Result<()> {
        let mut map = HashMap::new();
        for (i, n) in names.iter().enumerate() {
            map.insert(format!("m.{n}"), self.m[i].clone());
            map.insert(format!("v.{n}"), self.v[i].clone());
        }
        crate::checkpoint::save_tensors_atomic(&map, path)
    }

    pub fn load(&mut self, names: &[String], path: &Path, step: u64) -> Result<()> {
        let mut map = candle_core::safetensors::load(path, &Device::Cpu)?;
        for (i, n) in names.iter().enumerate() {
            for (key, slot) in [
                (format!("m.{n}"), &mut self.m[i]),
                (format!("v.{n}"), &mut self.v[i]),
            ] {
                let t = map.remove(&key).ok_or_else(|| PolicyError::Mismatch {
                    path: path.to_owned(),
                    what: format!("optimiser state has no {key}"),
                })?;
                if t.dims() != slot.dims() {
                    return Err(PolicyError::Mismatch {
                        path: path.to_owned(),
                        what: format!(
                            "{key} is {:?}, the network wants {:?}",
                            t.dims(),
                            slot.dims()
                        ),
                    });
                }
                *slot = t;
            }
        }
        self.step = step;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_by_lr_against_the_gradient_sign() {
        // Adam's first step is lr · g / (|g| + eps') ≈ lr · sign(g)
        let var = Var::from_slice(&[1.0f32, -2.0], 2, &Device::Cpu).unwrap();
        let mut adam = Adam::new(std::slice::from_ref(&var), 1e-8).unwrap();
        let g = Tensor::from_slice(&[0.5f32, -3.0], 2, &Device::Cpu).unwrap();
        adam.apply(std::slice::from_ref(&var), &[g], 0.1).unwrap();
        let v = var.as_tensor().to_vec1::<f32>().unwrap();
        assert!(
            (v[0] - 0.9).abs() < 1e-6 && (v[1] + 1.9).abs() < 1e-6,
            "{v:?}"
        );
    }

    /// A later layer's gradient from a real backward pass tracks the earlier layer's
    /// activations; after a step, neither the gradients taken nor the moments keep a graph,
    /// so memory stays flat over updates.
    #[test]
    fn the_moments_keep_no_graph_of_the_minibatches() {
        let dev = Device::Cpu;
        let vars = [
            Var::from_slice(&[1.0f32, -2.0, 0.5, 1.5], (2, 2), &dev).unwrap(),
            Var::from_slice(&[0.3f32, -0.7], (1, 2), &dev).unwrap(),
        ];
        let mut adam = Adam::new(&vars, 1e-8).unwrap();
        for step in 0..3 {
            let x = Tensor::from_slice(&[0.5f32, step as f32, 1.0, -1.0], (2, 2), &dev).unwrap();
            let hidden = vars[0].as_tensor().matmul(&x).unwrap().relu().unwrap();
            let y = vars[1].as_tensor().matmul(&hidden).unwrap();
            let grads = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
            // what candle hands back tracks the ops (the reason for detaching)
            assert!(grads.get(vars[1].as_tensor()).unwrap().track_op());
            let g = Adam::gradients(&vars, &grads).unwrap();
            assert!(g.iter().all(|g| !g.track_op()));
            adam.apply(&vars, &g, 0.01).unwrap();
            assert!(adam.m.iter().chain(&adam.v).all(|t| !t.track_op()));
        }
    }

    #[test]
    fn clip_scales_to_the_max_norm() {
        let dev = Device::Cpu;
        let mut g = vec![
            Tensor::from_slice(&[3.0f32], 1, &dev).unwrap(),
            Tensor::from_slice(&[4.0f32], 1, &dev).unwrap(),
        ];
        let norm = Adam::clip_global_norm(&mut g, 0.5).unwrap();
        assert!((norm - 5.0).abs() < 1e-9);
        let a = g[0].to_vec1::<f32>().unwrap()[0];
        let b = g[1].to_vec1::<f32>().unwrap()[0];
        assert!(((a * a + b * b).sqrt() - 0.5).abs() < 1e-5);
    }
}
