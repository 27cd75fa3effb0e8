//! The scripted agent: walk forward, turn away from walls.

use super::Policy;
use vantage_sim_bridge::wire::{FrameView, Primitive};

/// Walks forward; turns away (90° left in 10° steps) from a wall closer than `clearance_m`
/// in the centre of the depth image, or after a collision.
pub struct ScriptedPolicy {
    pub clearance_m: f32,
    turns_left: u32,
    /// The episode of the last frame: a turn under way does not carry into the next one.
    episode: Option<u64>,
}

impl ScriptedPolicy {
    pub fn new() -> Self {
        ScriptedPolicy {
            clearance_m: 1.0,
            turns_left: 0,
            episode: None,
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
        if self.episode != Some(frame.header.episode_id) {
            self.episode = Some(frame.header.episode_id);
            self.turns_left = 0;
        }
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
