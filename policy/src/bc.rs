//! Behaviour cloning: cross-entropy of the policy head against a teacher's actions (the
//! frontier explorer's, decided on the same frames), a warm start for PPO.

use crate::adam::Adam;
use crate::net::{log_probs, ActorCritic};
use crate::ppo::shuffled;
use crate::{Result, FEATURES};
use candle_core::Tensor;
use rand_chacha::ChaCha8Rng;

#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct BcStats {
    /// Mean cross-entropy over the last epoch, nats.
    pub loss: f32,
    /// Fraction of samples where the policy's greedy action is the teacher's (last epoch).
    pub accuracy: f32,
}

/// `epochs` passes of shuffled minibatches over (obs, features, teacher action).
#[allow(clippy::too_many_arguments)]
pub fn train(
    net: &ActorCritic,
    adam: &mut Adam,
    obs: &[f32],
    features: &[f32],
    actions: &[u32],
    epochs: usize,
    minibatch: usize,
    lr: f64,
    max_grad_norm: f64,
    rng: &mut ChaCha8Rng,
) -> Result<BcStats> {
    let n = actions.len();
    let obs_len = net.arch.obs.len();
    let mut stats = BcStats::default();
    for _ in 0..epochs {
        let (mut loss_sum, mut hits) = (0f32, 0usize);
        for chunk in shuffled(n, rng).chunks(minibatch.max(1)) {
            let mut o = Vec::with_capacity(chunk.len() * obs_len);
            let mut f = Vec::with_capacity(chunk.len() * FEATURES);
            let mut a = Vec::with_capacity(chunk.len());
            for &i in chunk {
                o.extend_from_slice(&obs[i * obs_len..(i + 1) * obs_len]);
                f.extend_from_slice(&features[i * FEATURES..(i + 1) * FEATURES]);
                a.push(actions[i]);
            }
            let (ot, ft) = net.inputs(&o, &f, chunk.len())?;
            let out = net.forward(&ot, &ft)?;
            let lp = log_probs(&out.logits)?;
            let at = Tensor::from_slice(&a, (chunk.len(), 1), &net.device)?;
            let loss = lp.gather(&at, 1)?.mean_all()?.neg()?;
            let greedy = out.logits.argmax(1)?.to_vec1::<u32>()?;
            hits += greedy.iter().zip(&a).filter(|(g, t)| g == t).count();
            loss_sum += loss.to_scalar::<f32>()? * chunk.len() as f32;
            let grads = loss.backward()?;
            let mut g = Adam::gradients(&net.vars, &grads)?;
            Adam::clip_global_norm(&mut g, max_grad_norm)?;
            adam.apply(&net.vars, &g, lr)?;
        }
        stats = BcStats {
            loss: loss_sum / n.max(1) as f32,
            accuracy: hits as f32 / n.max(1) as f32,
        };
    }
    Ok(stats)
}
