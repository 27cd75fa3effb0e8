//! The agents behind one trait, [`Policy`]: what the loop asks for an action. `random`,
//! `scripted` (walk, turn at walls), `frontier` (classical exploration), `closeup` (frontier,
//! then close-up views of every surface) and `learned` (a PPO checkpoint, allocation-free
//! inference).

use vantage_sim_bridge::wire::{FrameView, Primitive};

pub mod frontier;
pub mod learned;
pub mod random;
pub mod scripted;
pub use frontier::{FrontierConfig, FrontierPolicy};
pub use learned::LearnedPolicy;
pub use random::RandomPolicy;
pub use scripted::{centre_depth_m, ScriptedPolicy};

pub trait Policy {
    fn name(&self) -> &'static str;
    /// Decides on a validated frame; `collided` reports the last step. Bounded, no allocation.
    fn decide(&mut self, frame: &FrameView, collided: bool) -> Primitive;
    /// For drivers that need the concrete policy back (training reads the learned
    /// policy's last decision).
    fn as_any_mut(&mut self) -> Option<&mut dyn std::any::Any> {
        None
    }
    /// The agent's own top-down map, for a viewer: fills `out` (within its capacity: no
    /// allocation) and says whether it did. Agents without a map keep the default.
    fn top_down(&self, _out: &mut TopDown) -> bool {
        false
    }
}

/// An agent's top-down map as RGB8: `side × side` cells of `cell_m` metres; row `r`, column
/// `c` is the cell at world `(x, z) = origin + (c, r) · cell_m`. Unknown cells are dark grey,
/// free light grey, occupied black (green once seen up close), the goal red.
#[derive(Debug, Clone, Default)]
pub struct TopDown {
    pub side: u32,
    pub cell_m: f32,
    pub origin: (f32, f32),
    pub rgb: Vec<u8>,
}

impl TopDown {
    /// Room for a `side × side` map, allocated now.
    pub fn with_side(side: usize) -> Self {
        TopDown {
            rgb: Vec::with_capacity(side * side * 3),
            ..TopDown::default()
        }
    }
}

/// Who decides — the one description of an agent that `vantage run`'s settings, the
/// evaluation and the experiment matrix all build from. Written as `random`, `scripted`,
/// `frontier`, `closeup`, or the path of a trained checkpoint (a run folder with `policy.json`, or the
/// `.json` itself).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AgentSpec {
    /// Seeded uniform motion primitives.
    Random,
    /// Walk forward, turn away from walls.
    Scripted,
    /// Frontier exploration over an occupancy grid from depth.
    Frontier,
    /// Frontier exploration, then close-up views of every wall and obstacle
    /// ([`FrontierConfig::closeup`]).
    Closeup,
    /// A trained PPO checkpoint.
    Learned(std::path::PathBuf),
}

/// How an [`AgentSpec`] becomes a policy: what the agents other than the named one ignore.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentOptions {
    /// Seeds the random agent and a sampling learned agent.
    pub seed: u64,
    /// Learned: the most likely action, or a sample.
    pub choice: learned::Choice,
    /// Scripted: turn away from anything nearer than this, metres.
    pub clearance_m: f32,
    pub frontier: FrontierConfig,
}

impl Default for AgentOptions {
    fn default() -> Self {
        AgentOptions {
            seed: 0,
            choice: learned::Choice::Greedy,
            clearance_m: ScriptedPolicy::new().clearance_m,
            frontier: FrontierConfig::default(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("agent {0:?}: not `random`, `scripted`, `frontier`, `closeup`, or a checkpoint (a folder with policy.json, e.g. policies/goal_sector)")]
pub struct UnknownAgent(pub String);

impl std::str::FromStr for AgentSpec {
    type Err = UnknownAgent;
    fn from_str(s: &str) -> Result<Self, UnknownAgent> {
        match s {
            "random" => Ok(AgentSpec::Random),
            "scripted" => Ok(AgentSpec::Scripted),
            "frontier" => Ok(AgentSpec::Frontier),
            "closeup" => Ok(AgentSpec::Closeup),
            path => {
                let p = learned::resolve_checkpoint(std::path::Path::new(path));
                let exists = p.join("policy.json").exists()
                    || (p.is_file() && p.extension().is_some_and(|e| e == "json"));
                if exists {
                    Ok(AgentSpec::Learned(p))
                } else {
                    Err(UnknownAgent(path.to_string()))
                }
            }
        }
    }
}

impl AgentSpec {
    /// A short name for tables: the kind, or the checkpoint's folder name.
    pub fn label(&self) -> String {
        match self {
            AgentSpec::Random => "random".into(),
            AgentSpec::Scripted => "scripted".into(),
            AgentSpec::Frontier => "frontier".into(),
            AgentSpec::Closeup => "closeup".into(),
            AgentSpec::Learned(p) => {
                let dir = if p.extension().is_some_and(|e| e == "json") {
                    p.parent().unwrap_or(p)
                } else {
                    p.as_path()
                };
                dir.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_else(|| p.display().to_string())
            }
        }
    }

    pub fn make(&self, o: &AgentOptions) -> Result<Box<dyn Policy>, vantage_policy::PolicyError> {
        Ok(match self {
            AgentSpec::Random => Box::new(RandomPolicy::new(o.seed)),
            AgentSpec::Scripted => {
                let mut p = ScriptedPolicy::new();
                p.clearance_m = o.clearance_m;
                Box::new(p)
            }
            AgentSpec::Frontier => Box::new(FrontierPolicy::new(o.frontier)),
            AgentSpec::Closeup => Box::new(FrontierPolicy::new(FrontierConfig {
                closeup_m: FrontierConfig::closeup().closeup_m,
                ..o.frontier
            })),
            AgentSpec::Learned(p) => Box::new(LearnedPolicy::from_checkpoint(p, o.choice, o.seed)?),
        })
    }
}
