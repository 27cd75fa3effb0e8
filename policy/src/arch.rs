//! What the network looks like and what it sees: the one description shared by the candle
//! network, the allocation-free forward and the checkpoint.

use serde::{Deserialize, Serialize};

/// Motion primitives the policy chooses among: move_forward, turn_left, turn_right
/// (the order of `Primitive::MOTIONS`).
pub const ACTIONS: usize = 3;

/// Non-image inputs: progress through the episode (0 → 1, saturating), the last step
/// collided, and the previous action one-hot (all zero at an episode's start).
pub const FEATURES: usize = 2 + ACTIONS;

/// How a frame becomes the network's image input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObsSpec {
    /// The frame is box-filtered down to this size.
    pub width: u32,
    pub height: u32,
    /// A fourth channel of depth (metres / [`crate::obs::DEPTH_SCALE_M`], clamped to 1).
    pub depth: bool,
    /// A last channel, "seen": per cell the share of its surface (depth within 3 m) that
    /// earlier frames of the episode saw, 1 where there is nothing new to see; the agent's
    /// memory of what it has looked at (needs depth). Checkpoints from before have none.
    #[serde(default)]
    pub seen: bool,
    /// Three more channels after those: the planner's occupancy grid around the agent,
    /// turned to its heading ([`MAP_CELL_M`] cells, row 0 ahead): obstacles, known floor,
    /// surface not yet seen from near — where it has been and what is left (needs a
    /// planner-backed action set).
    #[serde(default)]
    pub map: bool,
    /// Frames per episode the step feature is normalised by.
    pub episode_steps: u32,
}

/// Side of a cell of the map channels, metres (a 32-cell map spans 8 m).
pub const MAP_CELL_M: f32 = 0.25;
/// Channels the map adds.
pub const MAP_CHANNELS: usize = 3;

impl ObsSpec {
    pub fn channels(&self) -> usize {
        3 + self.depth as usize + self.seen as usize + MAP_CHANNELS * self.map as usize
    }
    /// Where the seen channel starts in the input (after colour and depth).
    pub fn seen_offset(&self) -> usize {
        (3 + self.depth as usize) * (self.width * self.height) as usize
    }
    /// Where the map channels start in the input (after colour, depth and seen).
    pub fn map_offset(&self) -> usize {
        self.seen_offset() + self.seen as usize * (self.width * self.height) as usize
    }
    pub fn len(&self) -> usize {
        self.channels() * (self.width * self.height) as usize
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Default for ObsSpec {
    fn default() -> Self {
        ObsSpec {
            width: 64,
            height: 64,
            depth: true,
            seen: false,
            map: false,
            episode_steps: 128,
        }
    }
}

/// What the policy's three outputs do.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionSet {
    /// move_forward, turn_left, turn_right: the policy drives.
    #[default]
    Motions,
    /// Follow the frontier planner one step, turn left, turn right: a planner drives to the
    /// nearest frontier over its occupancy grid (the memory of where the agent has been),
    /// and the policy decides when to stop and look around instead. Turns never collide,
    /// so it bumps into walls no more often than the planner does.
    PlannerOrTurn,
    /// Where the planner goes next: its nearest goal (a frontier, else a place to look at
    /// unseen surface from near) ahead (within 60° of the heading), on the left or on the
    /// right; the nearest anywhere when that sector has none. The policy chooses every
    /// [`Arch::decide_every`] frames and the planner drives in between: a decision the
    /// nearest-first planner cannot make (Active Neural SLAM's global policy over sectors).
    GoalSector,
}

impl ActionSet {
    /// A frontier planner drives (it builds the map the map channels show).
    pub fn has_planner(self) -> bool {
        matches!(self, ActionSet::PlannerOrTurn | ActionSet::GoalSector)
    }
}

/// The actor-critic: stride-2 3×3 convolutions (padding 1, ReLU), flattened, joined with the
/// features, one hidden ReLU layer, then a policy head (logits) and a value head.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arch {
    pub obs: ObsSpec,
    /// Output channels of each convolution.
    pub conv_channels: Vec<usize>,
    pub hidden: usize,
    /// Checkpoints from before the planner mode have none: `motions`.
    #[serde(default)]
    pub actions: ActionSet,
    /// The policy decides on every this many frames (1 before goal sectors); the frames
    /// between follow its last decision.
    #[serde(default = "every_frame")]
    pub decide_every: u32,
}

fn every_frame() -> u32 {
    1
}

impl Default for Arch {
    fn default() -> Self {
        Arch {
            obs: ObsSpec::default(),
            conv_channels: vec![16, 32, 32],
            hidden: 128,
            actions: ActionSet::Motions,
            decide_every: 1,
        }
    }
}

/// Output side of a stride-2, padding-1, 3×3 convolution.
pub fn conv_out(n: usize) -> usize {
    (n + 2 - 3) / 2 + 1
}

/// One parameter tensor: its name in checkpoints and its shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamShape {
    pub name: String,
    pub shape: Vec<usize>,
}

impl Arch {
    pub fn validate(&self) -> crate::Result<()> {
        let o = &self.obs;
        if o.width < 4 || o.height < 4 || o.width > 512 || o.height > 512 {
            return Err(crate::PolicyError::Arch(format!(
                "observation {}x{} is outside 4..512 pixels a side",
                o.width, o.height
            )));
        }
        if self.conv_channels.is_empty() || self.conv_channels.contains(&0) || self.hidden == 0 {
            return Err(crate::PolicyError::Arch(
                "conv_channels needs at least one non-zero layer and hidden must be > 0".into(),
            ));
        }
        if o.episode_steps == 0 {
            return Err(crate::PolicyError::Arch("episode_steps must be > 0".into()));
        }
        if o.map && !self.actions.has_planner() {
            return Err(crate::PolicyError::Arch(
                "the map channels show the planner's grid: set actions = \"goal_sector\" or \"planner_or_turn\"".into(),
            ));
        }
        if self.decide_every == 0
            || (self.decide_every > 1 && self.actions != ActionSet::GoalSector)
        {
            return Err(crate::PolicyError::Arch(format!(
                "decide_every = {}: it must be 1, or more with actions = \"goal_sector\" (the planner drives between decisions)",
                self.decide_every
            )));
        }
        if o.seen && !o.depth {
            return Err(crate::PolicyError::Arch(
                "the seen channel is computed from depth: set depth = true too".into(),
            ));
        }
        Ok(())
    }

    /// (channels, height, width) after each convolution.
    pub fn conv_dims(&self) -> Vec<(usize, usize, usize)> {
        let (mut h, mut w) = (self.obs.height as usize, self.obs.width as usize);
        self.conv_channels
            .iter()
            .map(|&c| {
                h = conv_out(h);
                w = conv_out(w);
                (c, h, w)
            })
            .collect()
    }

    /// Length of the flattened convolution output.
    pub fn flat(&self) -> usize {
        let (c, h, w) = *self
            .conv_dims()
            .last()
            .expect("validated: one conv at least");
        c * h * w
    }

    /// Every parameter in a fixed order (the order of checkpoints and optimiser state).
    pub fn params(&self) -> Vec<ParamShape> {
        let mut out = Vec::new();
        let mut cin = self.obs.channels();
        for (i, &c) in self.conv_channels.iter().enumerate() {
            out.push(ParamShape {
                name: format!("conv{i}.weight"),
                shape: vec![c, cin, 3, 3],
            });
            out.push(ParamShape {
                name: format!("conv{i}.bias"),
                shape: vec![c],
            });
            cin = c;
        }
        let dense = [
            ("hidden", self.hidden, self.flat() + FEATURES),
            ("policy", ACTIONS, self.hidden),
            ("value", 1, self.hidden),
        ];
        for (name, o, i) in dense {
            out.push(ParamShape {
                name: format!("{name}.weight"),
                shape: vec![o, i],
            });
            out.push(ParamShape {
                name: format!("{name}.bias"),
                shape: vec![o],
            });
        }
        out
    }

    pub fn param_count(&self) -> usize {
        self.params()
            .iter()
            .map(|p| p.shape.iter().product::<usize>())
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_shapes() {
        let a = Arch::default();
        assert_eq!(a.conv_dims(), vec![(16, 32, 32), (32, 16, 16), (32, 8, 8)]);
        assert_eq!(a.flat(), 2048);
        let p = a.params();
        assert_eq!(p.len(), 12);
        assert_eq!(p[0].shape, vec![16, 4, 3, 3]);
        assert_eq!(p[6].shape, vec![128, 2048 + FEATURES]);
        assert_eq!(p[8].shape, vec![ACTIONS, 128]);
    }
}
