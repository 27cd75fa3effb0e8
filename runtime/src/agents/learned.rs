//! The trained actor-critic as a loop policy: frame → observation (box filter into the
//! network's preallocated input) → allocation-free forward → sampled or greedy primitive.
//! Training reads each decision back ([`LearnedPolicy::take_decision`]); behaviour cloning
//! lets a teacher (the frontier explorer) act while the same observations are recorded.
//! With [`ActionSet::PlannerOrTurn`] the first output follows a frontier planner that sees
//! every frame (its occupancy grid is the agent's memory), the other two turn.

use super::frontier::{FrontierConfig, FrontierPolicy};
use super::Policy;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use vantage_policy::{checkpoint, ActionSet, Arch, Inference, PolicyError, ACTIONS, FEATURES};
use vantage_sim_bridge::wire::{FrameView, Primitive};

/// How an action is chosen from the logits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Choice {
    /// Sample from the policy (training; exploration when deployed).
    Sample,
    /// The most likely action (evaluation, deployment).
    Greedy,
}

impl Choice {
    /// `Greedy` when `greedy` (the settings' boolean), else `Sample`.
    pub fn greedy_if(greedy: bool) -> Choice {
        if greedy {
            Choice::Greedy
        } else {
            Choice::Sample
        }
    }
}

/// What the policy decided on one frame, for the trainer (the observation is
/// [`LearnedPolicy::observation`] until the next decision).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recorded {
    pub action: usize,
    pub log_prob: f32,
    pub value: f32,
    pub features: [f32; FEATURES],
}

pub struct LearnedPolicy {
    net: Inference,
    choice: Choice,
    rng: ChaCha8Rng,
    teacher: Option<Box<dyn Policy>>,
    /// Training: after this many decisions in an episode, answer `Stop` (the episode is over).
    end_after: Option<u32>,
    episode: Option<u64>,
    step: u32,
    previous: Option<usize>,
    last: Option<Recorded>,
    /// Frames without depth for a depth-using network (the depth channel reads 0).
    pub missing_depth: u64,
    /// The planner of [`ActionSet::PlannerOrTurn`]; it integrates every frame.
    planner: Option<FrontierPolicy>,
}

/// The index of a motion primitive in the network's outputs.
pub fn action_index(p: Primitive) -> Option<usize> {
    Primitive::MOTIONS.iter().position(|&m| m == p)
}

impl LearnedPolicy {
    pub fn new(
        arch: Arch,
        params: Vec<Vec<f32>>,
        choice: Choice,
        seed: u64,
    ) -> Result<Self, PolicyError> {
        let planner = (arch.actions == ActionSet::PlannerOrTurn)
            .then(|| FrontierPolicy::new(FrontierConfig::default()));
        Ok(LearnedPolicy {
            planner,
            net: Inference::new(arch, params)?,
            choice,
            rng: ChaCha8Rng::seed_from_u64(seed),
            teacher: None,
            end_after: None,
            episode: None,
            step: 0,
            previous: None,
            last: None,
            missing_depth: 0,
        })
    }

    /// From a checkpoint (a run folder, `.json` or `.safetensors`).
    pub fn from_checkpoint(path: &Path, choice: Choice, seed: u64) -> Result<Self, PolicyError> {
        let (ck, params) = checkpoint::load(path)?;
        Self::new(ck.arch, params, choice, seed)
    }

    pub fn arch(&self) -> &Arch {
        &self.net.arch
    }

    /// Training set-up: the episode length, a reseeded sampler, optionally a teacher.
    pub fn set_training(
        &mut self,
        end_after: Option<u32>,
        seed: u64,
        teacher: Option<Box<dyn Policy>>,
    ) {
        self.end_after = end_after;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.teacher = teacher;
    }

    pub fn set_choice(&mut self, choice: Choice) {
        self.choice = choice;
    }

    pub fn set_params(&mut self, params: &[Vec<f32>]) -> Result<(), PolicyError> {
        self.net.set_params(params)
    }

    /// The last decision, once.
    pub fn take_decision(&mut self) -> Option<Recorded> {
        self.last.take()
    }

    /// The observation of the last decision.
    pub fn observation(&self) -> &[f32] {
        self.net.input()
    }
}

impl Policy for LearnedPolicy {
    fn name(&self) -> &'static str {
        "learned"
    }

    fn decide(&mut self, frame: &FrameView, collided: bool) -> Primitive {
        let h = frame.header;
        if self.episode != Some(h.episode_id) {
            self.episode = Some(h.episode_id);
            self.step = 0;
            self.previous = None;
        }
        if self.end_after.is_some_and(|n| self.step >= n) {
            self.last = None;
            return Primitive::Stop;
        }
        let spec = self.net.arch.obs;
        if spec.depth && frame.depth_mm.is_none() {
            self.missing_depth += 1;
        }
        vantage_policy::obs::encode(
            &spec,
            frame.rgb,
            frame.depth_mm,
            h.width as usize,
            h.height as usize,
            self.net.input_mut(),
        );
        let features = vantage_policy::obs::features(&spec, self.step, collided, self.previous);
        let d = self.net.forward(&features);
        // the planner sees every frame, whichever output is taken
        let planned = self.planner.as_mut().map(|p| p.decide(frame, collided));
        let action = match (&mut self.teacher, self.choice) {
            (Some(t), _) => {
                let p = t.decide(frame, collided);
                match action_index(p) {
                    Some(a) => a,
                    None => {
                        // the teacher stopped: nothing to imitate on this frame
                        self.last = None;
                        return p;
                    }
                }
            }
            (None, Choice::Greedy) => d.greedy(),
            (None, Choice::Sample) => d.sample(self.rng.random::<f32>()),
        };
        self.last = Some(Recorded {
            action,
            log_prob: d.log_probs()[action],
            value: d.value,
            features,
        });
        self.step += 1;
        self.previous = Some(action);
        match planned {
            Some(p) if action == 0 => p,
            _ => Primitive::MOTIONS[action],
        }
    }

    fn as_any_mut(&mut self) -> Option<&mut dyn std::any::Any> {
        Some(self)
    }
}

const _: () = assert!(ACTIONS == Primitive::MOTIONS.len());

/// A checkpoint path as given or, when it is relative and missing from the working folder,
/// the committed one under the data root (the repository, or `/usr/share/vantage` from the
/// `.deb`), by the one rule of [`vantage_sim_bridge::assets`].
pub fn resolve_checkpoint(path: &std::path::Path) -> std::path::PathBuf {
    vantage_sim_bridge::assets::resolve(path)
}
