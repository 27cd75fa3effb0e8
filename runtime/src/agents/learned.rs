//! The trained actor-critic as a loop policy: frame → observation (box filter into the
//! network's preallocated input) → allocation-free forward → sampled or greedy primitive.
//! Training reads each decision back ([`LearnedPolicy::take_decision`]); behaviour cloning
//! lets a teacher (the frontier explorer) act while the same observations are recorded.
//! With [`ActionSet::PlannerOrTurn`] the first output follows a frontier planner that sees
//! every frame (its occupancy grid is the agent's memory), the other two turn; with
//! [`ActionSet::GoalSector`] the outputs choose where that planner goes next (ahead, left,
//! right), every `decide_every` frames (later while the planner still turns to its goal),
//! and the map channels show the network its grid.

use super::frontier::{yaw_of, FrontierConfig, FrontierPolicy, Sector};
use super::Policy;
use crate::reward::surface::{SeenVoxels, SurfaceConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use vantage_policy::{
    checkpoint, ActionSet, Arch, Inference, PolicyError, ACTIONS, FEATURES, MAP_CELL_M,
    MAP_CHANNELS,
};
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
    /// Training: after this many frames in an episode, answer `Stop` (the episode is over).
    end_after: Option<u32>,
    episode: Option<u64>,
    step: u32,
    /// Frames since the last decision (goal sectors decide every few frames).
    since_decision: u32,
    previous: Option<usize>,
    last: Option<Recorded>,
    /// Frames without depth for a depth-using network (the depth channel reads 0).
    pub missing_depth: u64,
    /// The planner of [`ActionSet::PlannerOrTurn`]; it integrates every frame.
    planner: Option<FrontierPolicy>,
    /// The memory behind the seen channel, when the network has one.
    seen: Option<SeenChannel>,
}

/// The "seen" observation channel: per cell of the network's input, the share of its
/// surface (depth within 3 m, the `surface` reward's voxels) that earlier frames of the
/// episode saw; 1 where nothing within range is in view. Buffers sized at construction.
pub struct SeenChannel {
    voxels: SeenVoxels,
    in_range: Vec<u16>,
    seen: Vec<u16>,
}

impl SeenChannel {
    pub fn new(cells: usize) -> Self {
        SeenChannel {
            voxels: SeenVoxels::new(SurfaceConfig::default()),
            in_range: vec![0; cells],
            seen: vec![0; cells],
        }
    }

    pub fn clear(&mut self) {
        self.voxels.clear();
    }

    /// Writes the channel of `frame` into `out` (`ow × oh` cells) from what earlier frames
    /// saw, then remembers the frame.
    pub fn fill(&mut self, frame: &FrameView, ow: usize, oh: usize, out: &mut [f32]) {
        let (w, h) = (frame.header.width as usize, frame.header.height as usize);
        self.in_range.fill(0);
        self.seen.fill(0);
        let (in_range, seen) = (&mut self.in_range, &mut self.seen);
        let stride = Self::stride(frame, ow, oh);
        self.voxels.query(frame, stride, |u, v, s| {
            if let Some(before) = s {
                let cell = (v * oh / h) * ow + u * ow / w;
                in_range[cell] += 1;
                seen[cell] += before as u16;
            }
        });
        self.voxels.observe(frame, stride, |_, _, _| {});
        for ((o, &n), &s) in out.iter_mut().zip(&self.in_range).zip(&self.seen) {
            *o = if n == 0 { 1.0 } else { s as f32 / n as f32 };
        }
    }

    /// Remembers `frame` without writing the channel (a frame between decisions).
    pub fn remember(&mut self, frame: &FrameView, ow: usize, oh: usize) {
        let stride = Self::stride(frame, ow, oh);
        self.voxels.observe(frame, stride, |_, _, _| {});
    }

    /// About four samples per cell of an `ow × oh` channel.
    fn stride(frame: &FrameView, ow: usize, oh: usize) -> usize {
        let (w, h) = (frame.header.width as usize, frame.header.height as usize);
        ((w / ow.max(1)).min(h / oh.max(1)) / 2).max(1)
    }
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
        let planner = arch
            .actions
            .has_planner()
            .then(|| FrontierPolicy::new(FrontierConfig::closeup()));
        let seen = arch
            .obs
            .seen
            .then(|| SeenChannel::new((arch.obs.width * arch.obs.height) as usize));
        Ok(LearnedPolicy {
            planner,
            seen,
            net: Inference::new(arch, params)?,
            choice,
            rng: ChaCha8Rng::seed_from_u64(seed),
            teacher: None,
            end_after: None,
            episode: None,
            step: 0,
            since_decision: 0,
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

    /// Training: the episode has run its `end_after` frames.
    pub fn episode_over(&self) -> bool {
        self.end_after.is_some_and(|n| self.step >= n)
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

    /// The planner's map (planner_or_turn); a network without a planner has none.
    fn top_down(&self, out: &mut super::TopDown) -> bool {
        self.planner.as_ref().is_some_and(|p| p.top_down(out))
    }

    fn decide(&mut self, frame: &FrameView, collided: bool) -> Primitive {
        let h = frame.header;
        if self.episode != Some(h.episode_id) {
            self.episode = Some(h.episode_id);
            self.step = 0;
            self.since_decision = u32::MAX;
            self.previous = None;
            if let Some(s) = &mut self.seen {
                s.clear();
            }
        }
        if self.episode_over() {
            self.last = None;
            return Primitive::Stop;
        }
        let arch = &self.net.arch;
        let (spec, actions) = (arch.obs, arch.actions);
        let (ow, oh) = (spec.width as usize, spec.height as usize);
        if !self.decision_due(arch.decide_every) {
            // between decisions (goal sectors): the memory and the planner see the frame, and
            // the planner drives on towards the chosen sector
            if let Some(s) = &mut self.seen {
                s.remember(frame, ow, oh);
            }
            self.last = None;
            self.step += 1;
            self.since_decision += 1;
            return match &mut self.planner {
                Some(p) => p.decide(frame, collided),
                None => Primitive::Stop,
            };
        }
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
        if let Some(s) = &mut self.seen {
            let offset = spec.seen_offset();
            s.fill(
                frame,
                ow,
                oh,
                &mut self.net.input_mut()[offset..offset + ow * oh],
            );
        }
        if let (true, Some(p)) = (spec.map, &self.planner) {
            // the grid as the planner holds it before this frame (the frame is in the
            // camera channels)
            let offset = spec.map_offset();
            p.egocentric_map(
                frame,
                MAP_CELL_M,
                ow,
                oh,
                &mut self.net.input_mut()[offset..offset + MAP_CHANNELS * ow * oh],
            );
        }
        let features = vantage_policy::obs::features(&spec, self.step, collided, self.previous);
        let d = self.net.forward(&features);
        // planner_or_turn: the planner sees every frame, whichever output is taken
        let planned = match (actions, &mut self.planner) {
            (ActionSet::PlannerOrTurn, Some(p)) => Some(p.decide(frame, collided)),
            _ => None,
        };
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
        self.since_decision = 1;
        self.previous = Some(action);
        match (actions, &mut self.planner) {
            (ActionSet::GoalSector, Some(planner)) => {
                let rotation = glam::Quat::from_array(h.world_from_camera.rotation_xyzw);
                let forward = rotation * glam::Vec3::Z;
                let heading = yaw_of(forward.x, forward.z);
                planner.set_sector(Some(Sector::of_choice(heading, action)), frame);
                planner.decide(frame, collided)
            }
            _ => match planned {
                Some(p) if action == 0 => p,
                _ => Primitive::MOTIONS[action],
            },
        }
    }

    fn as_any_mut(&mut self) -> Option<&mut dyn std::any::Any> {
        Some(self)
    }
}

/// A decision that falls due while the planner is still turning to the last one's goal waits
/// for the turn, up to this many times the cadence. A side sector's goal can lie 180° off,
/// 18 turns of 10°, more than the 8 frames between decisions: deciding mid-turn took the
/// next sector relative to a heading on its way round, so a network that kept choosing
/// "left" spun on the spot for the rest of the episode, and one choosing a side with no goal
/// turned back and forth between that side and the nearest goal elsewhere.
const DECISION_WAIT: u32 = 3;

impl LearnedPolicy {
    /// Whether this frame takes a decision: the episode's first, then every `every` frames,
    /// unless the planner is still turning to its goal (at most [`DECISION_WAIT`]·`every`).
    fn decision_due(&self, every: u32) -> bool {
        let every = every.max(1);
        if self.since_decision < every {
            return false;
        }
        let turning = self.planner.as_ref().is_some_and(|p| p.turning_to_goal());
        every == 1 || !turning || self.since_decision >= DECISION_WAIT * every
    }
}

const _: () = assert!(ACTIONS == Primitive::MOTIONS.len());

/// A checkpoint path as given or, when it is relative and missing from the working folder,
/// the committed one under the data root (the repository, or `/usr/share/vantage` from the
/// `.deb`), by the one rule of [`vantage_sim_bridge::assets`].
pub fn resolve_checkpoint(path: &std::path::Path) -> std::path::PathBuf {
    vantage_sim_bridge::assets::resolve(path)
}
