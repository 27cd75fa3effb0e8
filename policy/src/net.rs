//! The actor-critic on candle, for training: parameters are `Var`s in [`Arch::params`] order.

use crate::{Arch, Result, ACTIONS, FEATURES};
use candle_core::{DType, Device, Tensor, Var, D};

pub struct ActorCritic {
    pub arch: Arch,
    /// One per [`Arch::params`] entry, same order.
    pub vars: Vec<Var>,
    pub device: Device,
}

/// Logits `[B, ACTIONS]` and values `[B]`.
pub struct Output {
    pub logits: Tensor,
    pub values: Tensor,
}

impl ActorCritic {
    /// Orthogonally initialised from `seed`.
    pub fn new(arch: Arch, seed: u64) -> Result<Self> {
        arch.validate()?;
        let values = crate::init::initial_values(&arch, seed);
        Self::from_values(arch, &values)
    }

    pub fn from_values(arch: Arch, values: &[Vec<f32>]) -> Result<Self> {
        arch.validate()?;
        let device = Device::Cpu;
        let vars = arch
            .params()
            .iter()
            .zip(values)
            .map(|(p, v)| Var::from_slice(v, p.shape.as_slice(), &device))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(ActorCritic { arch, vars, device })
    }

    /// Every parameter's values, flattened, in order.
    pub fn values(&self) -> Result<Vec<Vec<f32>>> {
        self.vars
            .iter()
            .map(|v| Ok(v.as_tensor().flatten_all()?.to_vec1::<f32>()?))
            .collect()
    }

    /// `obs`: `[B, C, H, W]`, `features`: `[B, FEATURES]`.
    pub fn forward(&self, obs: &Tensor, features: &Tensor) -> Result<Output> {
        let n_conv = self.arch.conv_channels.len();
        let mut x = obs.clone();
        for i in 0..n_conv {
            let w = self.vars[2 * i].as_tensor();
            let b = self.vars[2 * i + 1].as_tensor();
            x = x
                .conv2d(w, 1, 2, 1, 1)?
                .broadcast_add(&b.reshape((1, b.dims1()?, 1, 1))?)?
                .relu()?;
        }
        let x = Tensor::cat(&[&x.flatten_from(1)?, features], 1)?;
        let dense = |x: &Tensor, k: usize| -> candle_core::Result<Tensor> {
            let w = self.vars[2 * n_conv + 2 * k].as_tensor();
            let b = self.vars[2 * n_conv + 2 * k + 1].as_tensor();
            x.matmul(&w.t()?)?.broadcast_add(b)
        };
        let h = dense(&x, 0)?.relu()?;
        let logits = dense(&h, 1)?;
        let values = dense(&h, 2)?.squeeze(D::Minus1)?;
        Ok(Output { logits, values })
    }

    /// Builds input tensors from flat host buffers of `batch` observations.
    pub fn inputs(&self, obs: &[f32], features: &[f32], batch: usize) -> Result<(Tensor, Tensor)> {
        let o = &self.arch.obs;
        let obs = Tensor::from_slice(
            obs,
            (batch, o.channels(), o.height as usize, o.width as usize),
            &self.device,
        )?;
        let features = Tensor::from_slice(features, (batch, FEATURES), &self.device)?;
        Ok((obs, features))
    }

    pub fn zeros_like_params(&self) -> Result<Vec<Tensor>> {
        self.vars
            .iter()
            .map(|v| Ok(Tensor::zeros(v.shape(), DType::F32, &self.device)?))
            .collect()
    }
}

/// Log-probabilities `[B, ACTIONS]` from logits, numerically stable.
pub fn log_probs(logits: &Tensor) -> Result<Tensor> {
    Ok(candle_nn::ops::log_softmax(logits, D::Minus1)?)
}

const _: () = assert!(ACTIONS == 3);
