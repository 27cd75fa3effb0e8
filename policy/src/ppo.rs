//! PPO as CleanRL's reference implementation: GAE, the clipped surrogate, the clipped value
//! loss, an entropy bonus, per-minibatch advantage normalisation, shuffled minibatches over
//! several epochs, a global gradient-norm clip and Adam with an annealed learning rate.

use crate::adam::Adam;
use crate::net::{log_probs, ActorCritic};
use crate::{Result, FEATURES};
use candle_core::{Device, Tensor, D};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    pub learning_rate: f64,
    /// Linearly to 0 over the run.
    pub anneal_lr: bool,
    pub gamma: f32,
    pub gae_lambda: f32,
    pub clip: f32,
    pub clip_value_loss: bool,
    pub entropy_coef: f32,
    pub value_coef: f32,
    pub max_grad_norm: f64,
    pub epochs: usize,
    pub minibatches: usize,
    pub normalise_advantages: bool,
    pub adam_eps: f64,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            learning_rate: 2.5e-4,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            clip_value_loss: true,
            entropy_coef: 0.01,
            value_coef: 0.5,
            max_grad_norm: 0.5,
            epochs: 4,
            minibatches: 4,
            normalise_advantages: true,
            adam_eps: 1e-5,
        }
    }
}

/// Generalised advantage estimation over one environment's steps. `ends[t]`: the episode
/// ended after step t (nothing is bootstrapped across it); `next_value` is V of the state
/// after the last step, used unless the last step ends an episode.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    ends: &[bool],
    next_value: f32,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = rewards.len();
    let mut adv = vec![0f32; n];
    let mut last = 0f32;
    for t in (0..n).rev() {
        let next_v = if t + 1 < n { values[t + 1] } else { next_value };
        let live = if ends[t] { 0.0 } else { 1.0 };
        let delta = rewards[t] + gamma * next_v * live - values[t];
        last = delta + gamma * lambda * live * last;
        adv[t] = last;
    }
    let returns = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, returns)
}

/// What the policy saw and did at each of its decisions: the observation and features it
/// was given, the action it took, that action's log-probability and its value estimate.
/// An episode records them as it runs; a batch is its episodes' steps one after another.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Steps {
    pub obs: Vec<f32>,
    pub features: Vec<f32>,
    pub actions: Vec<u32>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
}

impl Steps {
    pub fn len(&self) -> usize {
        self.actions.len()
    }
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
    /// `other`'s steps after these.
    pub fn extend(&mut self, other: &Steps) {
        self.obs.extend_from_slice(&other.obs);
        self.features.extend_from_slice(&other.features);
        self.actions.extend_from_slice(&other.actions);
        self.log_probs.extend_from_slice(&other.log_probs);
        self.values.extend_from_slice(&other.values);
    }
}

/// A rollout flattened for the update (every environment's steps, any order), with each
/// step's advantage and return.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    pub steps: Steps,
    pub advantages: Vec<f32>,
    pub returns: Vec<f32>,
}

/// One minibatch's targets, as tensors.
pub struct Targets {
    pub actions: Tensor,
    pub old_log_probs: Tensor,
    pub old_values: Tensor,
    pub advantages: Tensor,
    pub returns: Tensor,
}

impl Targets {
    /// Advantages are normalised here (per minibatch) when `normalise` is set.
    pub fn new(
        actions: &[u32],
        old_log_probs: &[f32],
        old_values: &[f32],
        advantages: &[f32],
        returns: &[f32],
        normalise: bool,
    ) -> Result<Self> {
        let dev = Device::Cpu;
        let n = actions.len();
        let mut adv = advantages.to_vec();
        if normalise && n > 1 {
            let mean = adv.iter().sum::<f32>() / n as f32;
            let var = adv.iter().map(|a| (a - mean).powi(2)).sum::<f32>() / (n - 1) as f32;
            let std = var.sqrt();
            for a in &mut adv {
                *a = (*a - mean) / (std + 1e-8);
            }
        }
        Ok(Targets {
            actions: Tensor::from_slice(actions, (n, 1), &dev)?,
            old_log_probs: Tensor::from_slice(old_log_probs, n, &dev)?,
            old_values: Tensor::from_slice(old_values, n, &dev)?,
            advantages: Tensor::from_vec(adv, n, &dev)?,
            returns: Tensor::from_slice(returns, n, &dev)?,
        })
    }
}

/// The loss to minimise and its parts (as logged).
pub struct Losses {
    pub total: Tensor,
    pub policy: f32,
    pub value: f32,
    pub entropy: f32,
    pub approx_kl: f32,
    pub clip_fraction: f32,
}

/// `total = policy − entropy_coef · entropy + value_coef · value`, with CleanRL's
/// definitions (value loss `0.5 · mean(max(unclipped², clipped²))`, approx KL
/// `mean((r − 1) − log r)`).
pub fn losses(cfg: &PpoConfig, logits: &Tensor, values: &Tensor, t: &Targets) -> Result<Losses> {
    let lp_all = log_probs(logits)?;
    let new_lp = lp_all.gather(&t.actions, 1)?.squeeze(1)?;
    let log_ratio = (&new_lp - &t.old_log_probs)?;
    let ratio = log_ratio.exp()?;
    let clipped = ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip)?;
    let neg_adv = t.advantages.neg()?;
    let pg = (&neg_adv * &ratio)?
        .maximum(&(&neg_adv * &clipped)?)?
        .mean_all()?;
    let v_err = (values - &t.returns)?.sqr()?;
    let v_loss = if cfg.clip_value_loss {
        let v_clip = (&t.old_values + (values - &t.old_values)?.clamp(-cfg.clip, cfg.clip)?)?;
        let v_clip_err = (&v_clip - &t.returns)?.sqr()?;
        v_err.maximum(&v_clip_err)?.mean_all()?.affine(0.5, 0.0)?
    } else {
        v_err.mean_all()?.affine(0.5, 0.0)?
    };
    let entropy = (lp_all.exp()? * &lp_all)?
        .sum(D::Minus1)?
        .neg()?
        .mean_all()?;
    let total = ((&pg - entropy.affine(cfg.entropy_coef as f64, 0.0)?)?
        + v_loss.affine(cfg.value_coef as f64, 0.0)?)?;
    let ratio_d = ratio.detach();
    let approx_kl = ((&ratio_d - 1.0)? - log_ratio.detach())?
        .mean_all()?
        .to_scalar::<f32>()?;
    let clip_fraction = (&ratio_d - 1.0)?
        .abs()?
        .gt(cfg.clip as f64)?
        .to_dtype(candle_core::DType::F32)?
        .mean_all()?
        .to_scalar::<f32>()?;
    Ok(Losses {
        policy: pg.to_scalar()?,
        value: v_loss.to_scalar()?,
        entropy: entropy.to_scalar()?,
        total,
        approx_kl,
        clip_fraction,
    })
}

/// Means over the update's minibatches, plus explained variance of the rollout's values.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    pub approx_kl: f32,
    pub clip_fraction: f32,
    pub explained_variance: f32,
    pub grad_norm: f32,
    pub learning_rate: f64,
}

/// Fisher–Yates with the run's RNG (so a seed fixes the minibatches).
pub fn shuffled(n: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = rng.random_range(0..=i);
        idx.swap(i, j);
    }
    idx
}

/// Mean and population variance ((0, 0) for no samples).
pub fn mean_var(x: &[f32]) -> (f32, f32) {
    if x.is_empty() {
        return (0.0, 0.0);
    }
    let n = x.len() as f32;
    let m = x.iter().sum::<f32>() / n;
    (m, x.iter().map(|v| (v - m).powi(2)).sum::<f32>() / n)
}

/// Mean and population standard deviation ((0, 0) for no samples).
pub fn mean_std(x: &[f32]) -> (f32, f32) {
    let (m, v) = mean_var(x);
    (m, v.sqrt())
}

/// `1 − Var(returns − values) / Var(returns)` (NaN when the returns do not vary).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f32 {
    let residual: Vec<f32> = returns.iter().zip(values).map(|(r, v)| r - v).collect();
    let (_, vr) = mean_var(returns);
    let (_, vd) = mean_var(&residual);
    if vr == 0.0 {
        f32::NAN
    } else {
        1.0 - vd / vr
    }
}

/// One PPO update over `batch` at learning rate `lr`.
pub fn update(
    net: &ActorCritic,
    adam: &mut Adam,
    cfg: &PpoConfig,
    batch: &Batch,
    lr: f64,
    rng: &mut ChaCha8Rng,
) -> Result<UpdateStats> {
    let n = batch.steps.len();
    let obs_len = net.arch.obs.len();
    let mb_size = n.div_ceil(cfg.minibatches.max(1));
    let mut stats = UpdateStats {
        learning_rate: lr,
        explained_variance: explained_variance(&batch.steps.values, &batch.returns),
        ..Default::default()
    };
    let mut count = 0f32;
    let (mut obs, mut feat) = (Vec::new(), Vec::new());
    let (mut act, mut lp, mut val, mut adv, mut ret) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..cfg.epochs {
        let order = shuffled(n, rng);
        for chunk in order.chunks(mb_size) {
            obs.clear();
            feat.clear();
            act.clear();
            lp.clear();
            val.clear();
            adv.clear();
            ret.clear();
            let s = &batch.steps;
            for &i in chunk {
                obs.extend_from_slice(&s.obs[i * obs_len..(i + 1) * obs_len]);
                feat.extend_from_slice(&s.features[i * FEATURES..(i + 1) * FEATURES]);
                act.push(s.actions[i]);
                lp.push(s.log_probs[i]);
                val.push(s.values[i]);
                adv.push(batch.advantages[i]);
                ret.push(batch.returns[i]);
            }
            let (o, f) = net.inputs(&obs, &feat, chunk.len())?;
            let out = net.forward(&o, &f)?;
            let targets = Targets::new(&act, &lp, &val, &adv, &ret, cfg.normalise_advantages)?;
            let l = losses(cfg, &out.logits, &out.values, &targets)?;
            let grads = l.total.backward()?;
            let mut g = Adam::gradients(&net.vars, &grads)?;
            let norm = Adam::clip_global_norm(&mut g, cfg.max_grad_norm)?;
            adam.apply(&net.vars, &g, lr)?;
            stats.policy_loss += l.policy;
            stats.value_loss += l.value;
            stats.entropy += l.entropy;
            stats.approx_kl += l.approx_kl;
            stats.clip_fraction += l.clip_fraction;
            stats.grad_norm += norm as f32;
            count += 1.0;
        }
    }
    if count > 0.0 {
        stats.policy_loss /= count;
        stats.value_loss /= count;
        stats.entropy /= count;
        stats.approx_kl /= count;
        stats.clip_fraction /= count;
        stats.grad_norm /= count;
    }
    Ok(stats)
}
