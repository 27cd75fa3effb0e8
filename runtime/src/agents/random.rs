//! The random agent: a seeded uniform choice of motion primitive.

use super::Policy;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vantage_sim_bridge::wire::{FrameView, Primitive};

/// Seeded uniform choice over the motion primitives.
pub struct RandomPolicy {
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    pub fn new(seed: u64) -> Self {
        RandomPolicy {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl Policy for RandomPolicy {
    fn name(&self) -> &'static str {
        "random"
    }
    fn decide(&mut self, _frame: &FrameView, _collided: bool) -> Primitive {
        Primitive::MOTIONS[self.rng.random_range(0..Primitive::MOTIONS.len())]
    }
}
