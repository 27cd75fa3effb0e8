//! The environments' rollouts, one thread each: iceoryx2 ports stay on the thread that made
//! them, so each worker builds its environment ([`Env`]: loop, bridge or control client,
//! learned policy, scorer, episode-end terms, virtual clock) and then runs the episodes it
//! is sent. The trainer collects the episodes in environment order and every random choice
//! is seeded by `(seed, update, env, episode)`, so a run does not depend on which thread
//! finishes first: the log and the weights are those of running the environments in turn.

use super::config::TrainConfig;
use super::env::{Embedded, Env, Simulators};
use super::TrainError;
use crate::bridge_driver::BridgeDriver;
use crate::episode::terms::{EpisodeRewards, EpisodeTerms};
use crate::seeds::{derive_seed, unique_prefix};
use iceoryx2::prelude::*;
use std::ops::Range;
use std::sync::mpsc;
use std::sync::Arc;
use vantage_policy::ppo::Steps;
use vantage_policy::Arch;
use vantage_runtime::agents::learned::{Choice, LearnedPolicy};
use vantage_runtime::agents::{FrontierConfig, FrontierPolicy, Policy, RandomPolicy};
use vantage_runtime::clock::{Clock, SimClock};
use vantage_runtime::onboard::{LoopSettings, OnboardLoop};
use vantage_runtime::reward::mix::RewardMix;
use vantage_sim_bridge::server::{BridgeConfig, BridgeServer};
use vantage_sim_bridge::wire::OwnedFrame;
use vantage_sim_bridge::wire::{FrameHeader, Primitive, ServiceNames};

/// One episode's transitions.
#[derive(Default)]
pub struct Episode {
    pub steps: Steps,
    pub rewards: Vec<f32>,
    sequences: Vec<u64>,
    keyframes: Vec<OwnedFrame>,
    /// The episode's first frame (its start pose, size and intrinsics).
    start: Option<FrameHeader>,
    pub collisions: u32,
    pub terms: EpisodeTerms,
}

impl Episode {
    pub fn ret(&self) -> f32 {
        self.rewards.iter().sum()
    }
}

/// Who acts instead of the learned policy (which still records the observations).
#[derive(Debug, Clone, Copy)]
pub enum Teacher {
    /// Behaviour cloning's expert.
    Frontier(FrontierConfig),
    /// Seeded uniform primitives (the baseline of [`super::Trainer::evaluate`]), seeded per
    /// episode from `tag`.
    Random { tag: u64 },
}

impl Teacher {
    /// The teacher of episode `k` in environment `e`.
    fn policy(self, e: u64, k: u64) -> Box<dyn Policy> {
        match self {
            Teacher::Frontier(c) => Box::new(FrontierPolicy::new(c)),
            Teacher::Random { tag } => Box::new(RandomPolicy::new(derive_seed(tag, &[e, k]))),
        }
    }
}

/// What a worker is asked to do.
pub enum Job {
    /// Episodes `ks` of update `update`, in order.
    Episodes {
        update: u64,
        ks: Range<u64>,
        teacher: Option<Teacher>,
        with_terms: bool,
    },
    /// New network weights for the learned policy.
    Params(Arc<Vec<Vec<f32>>>),
    /// Sample or act greedily from now on.
    Choice(Choice),
}

type Reply = Result<Vec<Episode>, TrainError>;

/// A worker thread and its two channels; dropping it ends the thread.
pub struct Worker {
    jobs: Option<mpsc::Sender<Job>>,
    replies: mpsc::Receiver<Reply>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// What a worker needs to build its environment.
pub struct Recipe {
    pub index: usize,
    pub config: TrainConfig,
    pub mix: RewardMix,
    pub arch: Arch,
    pub params: Arc<Vec<Vec<f32>>>,
    /// The embedded simulators (shared: a scene's simulator serves whichever environment
    /// holds it); `None` with external bridges.
    pub sims: Option<Arc<Simulators>>,
    /// `--rerun`: this environment's ticks go to the recording.
    pub tap: Option<vantage_runtime::tap::Tap>,
}

impl Worker {
    /// Starts the worker, which builds its environment and answers (the first reply) when it
    /// is built or failed to be.
    pub fn spawn(recipe: Recipe) -> Result<Worker, TrainError> {
        let (jobs, job_rx) = mpsc::channel::<Job>();
        let (reply_tx, replies) = mpsc::channel::<Reply>();
        let thread = std::thread::Builder::new()
            .name(format!("train-env{}", recipe.index))
            .spawn(move || {
                let mut rollout = match Rollout::new(recipe) {
                    Ok(r) => {
                        let _ = reply_tx.send(Ok(Vec::new()));
                        r
                    }
                    Err(e) => {
                        let _ = reply_tx.send(Err(e));
                        return;
                    }
                };
                for job in job_rx {
                    if reply_tx.send(rollout.run(job)).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| TrainError::Run(format!("starting an environment thread: {e}")))?;
        Ok(Worker {
            jobs: Some(jobs),
            replies,
            thread: Some(thread),
        })
    }

    pub fn send(&mut self, job: Job) -> Result<(), TrainError> {
        match self.jobs.as_ref().map(|j| j.send(job)) {
            Some(Ok(())) => Ok(()),
            _ => Err(self.stopped()),
        }
    }

    /// The answer to the oldest job not yet answered.
    pub fn reply(&mut self) -> Reply {
        match self.replies.recv() {
            Ok(reply) => reply,
            Err(_) => Err(self.stopped()),
        }
    }

    /// Why the thread is gone: its panic message, which the trainer reports instead of
    /// panicking itself.
    fn stopped(&mut self) -> TrainError {
        let why = match self.thread.take().map(|t| t.join()) {
            Some(Err(payload)) => payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic without a message".into()),
            _ => "it ended".into(),
        };
        TrainError::Run(format!("an environment thread has stopped: {why}"))
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.jobs.take(); // the thread's job loop ends
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A worker's state: its environment and what an episode needs besides.
struct Rollout {
    index: usize,
    env: Env,
    config: TrainConfig,
    obs_len: usize,
    sims: Option<Arc<Simulators>>,
    episode_rewards: EpisodeRewards,
    clock: SimClock,
    tap: Option<vantage_runtime::tap::Tap>,
    ticks: u64,
}

impl Rollout {
    fn new(r: Recipe) -> Result<Self, TrainError> {
        let c = &r.config;
        let policy = LearnedPolicy::new(r.arch.clone(), r.params.to_vec(), Choice::Sample, 0)?;
        let scorer = c.reward.scorer(&r.mix, c.normalise_steps())?;
        let settings = LoopSettings::lock_step(c.width, c.height);
        let env = if let Some(prefix) = c.external.prefixes.get(r.index) {
            Env::External(Box::new(BridgeDriver::new(
                &ServiceNames::with_prefix(prefix),
                Box::new(policy),
                scorer,
                settings,
                c.external.timeouts(),
            )?))
        } else {
            let names =
                ServiceNames::with_prefix(&format!("{}/env{}", unique_prefix("train"), r.index));
            let sims = r.sims.as_ref().expect("embedded environments have scenes");
            let scene = r.index % sims.scene_count();
            let sim = sims.take(scene)?;
            let server =
                BridgeServer::<local::Service>::new(sim, BridgeConfig::lock_step(names.clone()))?;
            let mut lp =
                OnboardLoop::<local::Service>::new(&names, Box::new(policy), scorer, settings)?;
            lp.start_lock_step()?;
            Env::Embedded(Box::new(Embedded { server, lp, scene }))
        };
        Ok(Rollout {
            index: r.index,
            env,
            obs_len: r.arch.obs.len(),
            episode_rewards: EpisodeRewards::new(&r.mix.episode, c.episode_rewards.clone()),
            config: r.config,
            sims: r.sims,
            clock: SimClock::default(),
            tap: r.tap,
            ticks: 0,
        })
    }

    fn run(&mut self, job: Job) -> Reply {
        match job {
            Job::Episodes {
                update,
                ks,
                teacher,
                with_terms,
            } => {
                let e = self.index as u64;
                ks.map(|k| self.episode(update, k, teacher.map(|t| t.policy(e, k)), with_terms))
                    .collect()
            }
            Job::Params(params) => {
                self.env.learned().set_params(&params)?;
                Ok(Vec::new())
            }
            Job::Choice(choice) => {
                self.env.learned().set_choice(choice);
                Ok(Vec::new())
            }
        }
    }

    /// Runs one episode: `episode_steps` decisions, the terminal frame scored, then the
    /// episode-end terms when `with_terms`.
    fn episode(
        &mut self,
        update: u64,
        k: u64,
        teacher: Option<Box<dyn Policy>>,
        with_terms: bool,
    ) -> Result<Episode, TrainError> {
        let c = &self.config;
        let e = self.index as u64;
        let steps = c.episode_steps;
        let per_update = c.envs as u64 * c.episodes_per_update as u64;
        let slot = update
            .wrapping_mul(per_update)
            .wrapping_add(e * c.episodes_per_update as u64 + k);
        let seed = derive_seed(c.seed, &[update, e, k, 1]);
        let sample_seed = derive_seed(c.seed, &[update, e, k, 2]);
        match &mut self.env {
            Env::External(env) => env.new_episode(seed)?,
            Env::Embedded(env) => {
                let sims = self
                    .sims
                    .as_ref()
                    .expect("embedded environments have scenes");
                let scene = (slot % sims.scene_count() as u64) as usize;
                env.new_episode(sims, scene, seed, self.clock.now_ns())?;
            }
        }
        let env = &mut self.env;
        env.learned()
            .set_training(Some(steps), sample_seed, teacher);
        let mut ep = Episode::default();
        let collect = with_terms;
        // T decisions and the terminal tick; a teacher's stops add ticks (capped)
        let cap = 4 * steps as usize + 16;
        let mut ticks = 0;
        loop {
            let (keyframes, start) = (&mut ep.keyframes, &mut ep.start);
            let tap = &mut self.tap;
            let out = env.tick(&mut self.clock, |frame, score| {
                start.get_or_insert(*frame.header);
                if collect && score.keyframe {
                    keyframes.push(OwnedFrame::of(frame));
                }
                if let Some(t) = tap.as_mut() {
                    t.frame(frame, score);
                }
            })?;
            self.ticks += 1;
            if let Some(t) = self.tap.as_mut() {
                t.agent(env.learned());
                t.tick(self.ticks, &out);
            }
            if let (Some(credit), Some(score)) = (out.credit, out.score) {
                // the decision behind the action (with decisions every few frames, the last
                // one at or before it: its reward is what the frames it steers earn)
                match ep
                    .sequences
                    .iter()
                    .rposition(|&s| s <= credit.action_sequence)
                {
                    Some(i) => ep.rewards[i] += score.reward,
                    // only a teacher's stop before any decision leaves a frame unclaimed
                    None => debug_assert!(
                        score.reward == 0.0 || ep.sequences.is_empty(),
                        "a frame's reward {} belongs to no decision",
                        score.reward
                    ),
                }
            }
            ep.collisions += out.collided as u32;
            let policy = env.learned();
            if let Some(d) = policy.take_decision() {
                let s = &mut ep.steps;
                s.obs
                    .extend_from_slice(&policy.observation()[..self.obs_len]);
                s.features.extend_from_slice(&d.features);
                s.actions.push(d.action as u32);
                s.log_probs.push(d.log_prob);
                s.values.push(d.value);
                ep.rewards.push(0.0);
                ep.sequences.push(out.action_sequence);
            }
            let done = out.action == Some(Primitive::Stop) && policy.episode_over();
            ticks += 1;
            if done || ticks >= cap {
                break;
            }
        }
        if let (true, false, Some(start)) = (with_terms, ep.rewards.is_empty(), ep.start) {
            let mut truth = self.env.ground_truth();
            ep.terms = self.episode_rewards.evaluate(
                update,
                truth.as_mut(),
                &start,
                seed,
                &ep.keyframes,
            )?;
            *ep.rewards.last_mut().expect("non-empty") += ep.terms.total;
        }
        ep.keyframes.clear();
        Ok(ep)
    }
}
