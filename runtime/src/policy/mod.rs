//! Policies behind one trait: what the loop asks for an action.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vantage_sim_bridge::wire::{FrameView, Primitive};

pub trait Policy {
    fn name(&self) -> &'static str;
    /// Decides on a validated frame; `collided` reports the last step. Bounded, no allocation.
    fn decide(&mut self, frame: &FrameView, collided: bool) -> Primitive;
    /// For drivers that need the concrete policy back (training reads the learned
    /// policy's last decision).
    fn as_any_mut(&mut self) -> Option<&mut dyn std::any::Any> {
        None
    }
}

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

/// Walks forward; turns away (90° left in 10° steps) from a wall closer than `clearance_m`
/// in the centre of the depth image, or after a collision.
pub struct ScriptedPolicy {
    pub clearance_m: f32,
    turns_left: u32,
}

impl ScriptedPolicy {
    pub fn new() -> Self {
        ScriptedPolicy {
            clearance_m: 1.0,
            turns_left: 0,
        }
    }
}

impl Default for ScriptedPolicy {
    fn default() -> Self {
        Self::new()
    }
}

/// Nearest valid depth (metres) in the central eighth of the image; None without depth.
pub fn centre_depth_m(frame: &FrameView) -> Option<f32> {
    let depth = frame.depth_mm?;
    let (w, h) = (frame.header.width as usize, frame.header.height as usize);
    let (x0, x1, y0, y1) = (w * 7 / 16, w * 9 / 16 + 1, h * 7 / 16, h * 9 / 16 + 1);
    let mut nearest = u16::MAX;
    for y in y0..y1.min(h) {
        for &d in &depth[y * w + x0..y * w + x1.min(w)] {
            if d > 0 && d < nearest {
                nearest = d;
            }
        }
    }
    (nearest != u16::MAX).then(|| nearest as f32 / 1000.0)
}

impl Policy for ScriptedPolicy {
    fn name(&self) -> &'static str {
        "scripted"
    }
    fn decide(&mut self, frame: &FrameView, collided: bool) -> Primitive {
        if self.turns_left == 0 {
            let near = centre_depth_m(frame).is_some_and(|d| d < self.clearance_m);
            if near || collided {
                self.turns_left = 9;
            }
        }
        if self.turns_left > 0 {
            self.turns_left -= 1;
            return Primitive::TurnLeft;
        }
        Primitive::MoveForward
    }
}

pub mod frontier;
pub mod learned;
pub use frontier::{FrontierConfig, FrontierPolicy};
pub use learned::LearnedPolicy;
