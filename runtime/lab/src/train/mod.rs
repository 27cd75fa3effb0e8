//! Offline training through the very loop that deploys: N environments, each an embedded
//! simulator in lock-step behind a [`BridgeServer`] and an [`OnboardLoop`] over
//! `local::Service` with the virtual clock — or a lock-step bridge in another process
//! (`vantage sim`, the Python bridge serving Habitat-Sim) driven over `ipc` and the control
//! service, see [`env`]; the [`LearnedPolicy`] in the loop records each
//! decision, rewards come back through the loop's credit, and PPO (or behaviour cloning
//! from the frontier explorer) updates the network between rollouts. The environments roll
//! out at once, each on its own thread ([`workers`]).
//!
//! Every update boundary is also an episode boundary, and every random choice (start
//! poses, scenes, action samples, minibatches) is derived from `(seed, update, env,
//! episode)`, and episodes are gathered in environment order: a run resumed from its folder
//! writes the same log as one never interrupted, and the threads' timing changes nothing.

pub mod cli;
pub mod config;
pub mod env;
pub mod log;
pub mod scenes;
pub mod workers;

use crate::episode::terms::{EpisodeRewards, EpisodeTerms};
use crate::seeds::derive_seed;
use config::TrainConfig;
use env::Simulators;
use log::{LogWriter, UpdateLog};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use vantage_policy::adam::Adam;
use vantage_policy::ppo::{self, Batch};
use vantage_policy::{bc, checkpoint, ActorCritic, FEATURES};
use vantage_runtime::agents::learned::Choice;
use vantage_runtime::reward::mix::RewardMix;
use vantage_sim_bridge::sim::render::Gpu;
use vantage_sim_bridge::sim::SimConfig;
use workers::{Episode, Job, Recipe, Teacher, Worker};

pub(crate) use crate::error::io;
/// Training's errors are the offline commands' one error.
pub use crate::error::LabError as TrainError;

/// Resume state, written last at each checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunState {
    /// Updates completed.
    pub update: u64,
    pub steps: u64,
    pub episodes: u64,
    /// Lines of `log.jsonl` that belong to the completed updates.
    pub log_lines: usize,
    pub optimiser_step: u64,
    pub bc_done: bool,
    /// The folder (below the run's) holding this state's weights and optimiser moments.
    /// Each checkpoint writes a new one and this file, written last, names it: a kill at
    /// any point leaves a state whose files are all from one update. Runs from before
    /// this field kept them in `resume/`.
    #[serde(default = "legacy_resume_dir")]
    pub resume_dir: String,
}

fn legacy_resume_dir() -> String {
    "resume".into()
}

/// What [`Trainer::run`] ends with.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    pub updates: u64,
    pub steps: u64,
    pub episodes: u64,
    pub interrupted: bool,
    pub last_mean_return: Option<f32>,
    pub seconds: f64,
}

pub struct Trainer {
    pub config: TrainConfig,
    pub out: PathBuf,
    mix: RewardMix,
    /// One per environment, each running its rollouts on its own thread.
    workers: Vec<Worker>,
    pub net: ActorCritic,
    adam: Adam,
    pub state: RunState,
    /// The episode-end terms' schedule (each worker evaluates its own episodes').
    episode_rewards: EpisodeRewards,
    log: LogWriter,
    pub history: Vec<UpdateLog>,
    /// `--rerun`: environment 0's ticks and every update's figures.
    recorder: Option<vantage_record::RunRecorder>,
}

impl Trainer {
    /// A new run in `out` (which must not hold one), or the run there resumed when
    /// `resume` is set. `init` seeds the weights from a checkpoint (fine-tuning).
    pub fn open(
        config: TrainConfig,
        out: &Path,
        init: Option<&Path>,
        resume: bool,
    ) -> Result<Self, TrainError> {
        Self::open_recorded(config, out, init, resume, None)
    }

    /// [`Trainer::open`], recording environment 0's ticks and each update's figures.
    pub fn open_recorded(
        config: TrainConfig,
        out: &Path,
        init: Option<&Path>,
        resume: bool,
        recorder: Option<vantage_record::RunRecorder>,
    ) -> Result<Self, TrainError> {
        let state_path = out.join("state.json");
        let (config, state) = if resume {
            let text = std::fs::read_to_string(&state_path).map_err(io(&state_path))?;
            let state: RunState = serde_json::from_str(&text)
                .map_err(|e| TrainError::Invalid(format!("{}: {e}", state_path.display())))?;
            let saved = TrainConfig::load(Some(&out.join("config.toml")), &[])?;
            // the saved run's settings; the caller may only raise the step budget (which
            // stretches the remaining learning-rate schedule)
            let config = TrainConfig {
                steps: config.steps.max(saved.steps),
                ..saved
            };
            (config, Some(state))
        } else {
            if state_path.exists() {
                return Err(TrainError::Invalid(format!(
                    "{} already holds a run: resume it with --resume, or pick another --out",
                    out.display()
                )));
            }
            (config, None)
        };
        config.validate()?;
        std::fs::create_dir_all(out).map_err(io(out))?;
        // what a killed earlier process over this folder left half-written
        vantage_runtime::files::remove_stale_temps(out);
        checkpoint::write_atomic(
            &out.join("config.toml"),
            toml::to_string_pretty(&config)
                .expect("the config serialises")
                .as_bytes(),
        )?;
        if config.opencv_threads > 0 {
            let _ = opencv::core::set_num_threads(config.opencv_threads);
        }
        let mix = config.mix()?;
        let scenes = if config.external.prefixes.is_empty() {
            scenes::parse_scenes(&config.scenes).map_err(TrainError::Run)?
        } else {
            Vec::new()
        };
        let arch = config.arch();
        let net = match (init, &state) {
            (_, Some(s)) => {
                let (ck, values) = checkpoint::load(&Self::resume_folder(out, s)?.join("policy"))?;
                ck.expect_arch(out, &arch)?;
                ActorCritic::from_values(arch.clone(), &values)?
            }
            (Some(path), None) => {
                let (ck, values) = checkpoint::load(path)?;
                ck.expect_arch(path, &arch)?;
                ActorCritic::from_values(arch.clone(), &values)?
            }
            (None, None) => ActorCritic::new(arch.clone(), config.seed)?,
        };
        let mut adam = Adam::new(&net.vars, config.ppo.adam_eps)?;
        let state = match state {
            Some(s) => {
                let names: Vec<String> = arch.params().into_iter().map(|p| p.name).collect();
                adam.load(
                    &names,
                    &Self::resume_folder(out, &s)?.join("optimiser.safetensors"),
                    s.optimiser_step,
                )?;
                s
            }
            None => RunState {
                update: 0,
                steps: 0,
                episodes: 0,
                log_lines: 0,
                optimiser_step: 0,
                bc_done: false,
                resume_dir: legacy_resume_dir(),
            },
        };
        let log = LogWriter::open(out, state.log_lines)?;
        let history = log::read_history(&out.join("log.jsonl"))?;
        let sims = match scenes.is_empty() {
            true => None,
            false => Some(Arc::new(Simulators::new(
                Arc::new(Gpu::new()?),
                scenes,
                SimConfig::sized(config.width, config.height),
            ))),
        };
        let episode_rewards = EpisodeRewards::new(&mix.episode, config.episode_rewards.clone());
        let mut t = Trainer {
            mix,
            workers: Vec::new(),
            net,
            adam,
            state,
            episode_rewards,
            log,
            history,
            out: out.to_owned(),
            config,
            recorder,
        };
        t.start_workers(sims)?;
        Ok(t)
    }

    /// Ends the recording: the environments are stopped first (their taps dropped), then
    /// the logger drains. `None` without `--rerun`.
    pub fn finish_recording(&mut self) -> Option<vantage_runtime::tap::TapStats> {
        let recorder = self.recorder.take()?;
        self.workers.clear();
        Some(recorder.finish(self.state.steps, &[], None))
    }

    /// The folder `state` names, refused if it would lie outside the run's.
    fn resume_folder(out: &Path, state: &RunState) -> Result<PathBuf, TrainError> {
        vantage_runtime::files::inside(out, &state.resume_dir)
            .map_err(|e| TrainError::Invalid(format!("{}: {e}", out.join("state.json").display())))
    }

    fn start_workers(&mut self, sims: Option<Arc<Simulators>>) -> Result<(), TrainError> {
        let params = Arc::new(self.net.values()?);
        for index in 0..self.config.envs {
            self.workers.push(Worker::spawn(Recipe {
                index,
                config: self.config.clone(),
                mix: self.mix.clone(),
                arch: self.net.arch.clone(),
                params: params.clone(),
                sims: sims.clone(),
                tap: match index {
                    0 => self.recorder.as_mut().and_then(|r| r.detach_tap()),
                    _ => None,
                },
            })?);
        }
        // the environments are built at once; each reports when it is ready
        for w in &mut self.workers {
            w.reply()?;
        }
        Ok(())
    }

    /// Sends each `(env, job)` to its worker (all run at once), then collects the answers
    /// in the order given: what the jobs give does not depend on which finishes first.
    fn dispatch(&mut self, jobs: Vec<(usize, Job)>) -> Result<Vec<Vec<Episode>>, TrainError> {
        let order: Vec<usize> = jobs.iter().map(|(e, _)| *e).collect();
        for (e, job) in jobs {
            self.workers[e].send(job)?;
        }
        // every reply is read, so a failed job leaves no answer queued for the next one
        let mut first_error = None;
        let mut out = Vec::with_capacity(order.len());
        for e in order {
            match self.workers[e].reply() {
                Ok(episodes) => out.push(episodes),
                Err(err) => {
                    first_error.get_or_insert(err);
                }
            }
        }
        first_error.map_or(Ok(out), Err)
    }

    /// [`Self::dispatch`] of `job(e)` to every environment.
    fn on_every_env(&mut self, job: impl Fn(usize) -> Job) -> Result<Vec<Episode>, TrainError> {
        let jobs = (0..self.workers.len()).map(|e| (e, job(e))).collect();
        Ok(self.dispatch(jobs)?.into_iter().flatten().collect())
    }

    /// Where this run's episodes come from, for the log line and checkpoint metadata.
    pub fn source(&self) -> String {
        match self.config.external.prefixes.as_slice() {
            [] => self.config.scenes.clone(),
            p => format!("external:{}", p.join(",")),
        }
    }

    fn push_params(&mut self) -> Result<(), TrainError> {
        let params = Arc::new(self.net.values()?);
        self.on_every_env(|_| Job::Params(params.clone()))?;
        Ok(())
    }

    /// Behaviour cloning from the frontier explorer (once per run, before PPO).
    fn behaviour_cloning(&mut self, progress: &indicatif::ProgressBar) -> Result<(), TrainError> {
        let c = self.config.clone();
        let (mut obs, mut features, mut actions) = (Vec::new(), Vec::new(), Vec::new());
        progress.set_message("behaviour cloning: recording the frontier explorer");
        // episode i runs in environment i mod envs, all environments at once
        let teachers: Vec<u64> = (0..c.bc.episodes as u64).collect();
        for round in teachers.chunks(c.envs) {
            // teacher episodes use update index u64::MAX − i: never a PPO update's seeds
            let jobs = round
                .iter()
                .map(|&i| {
                    let job = Job::Episodes {
                        update: u64::MAX - i,
                        ks: 0..1,
                        teacher: Some(Teacher::Frontier(c.frontier)),
                        with_terms: false,
                    };
                    ((i % c.envs as u64) as usize, job)
                })
                .collect();
            for ep in self.dispatch(jobs)?.iter().flatten() {
                obs.extend_from_slice(&ep.steps.obs);
                features.extend_from_slice(&ep.steps.features);
                actions.extend_from_slice(&ep.steps.actions);
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(c.seed, &[u64::MAX, 3]));
        let mut adam = Adam::new(&self.net.vars, c.ppo.adam_eps)?;
        let stats = bc::train(
            &self.net,
            &mut adam,
            &obs,
            &features,
            &actions,
            c.bc.epochs,
            c.bc.minibatch,
            c.bc.learning_rate,
            c.ppo.max_grad_norm,
            &mut rng,
        )?;
        let counts = (0..3)
            .map(|a| actions.iter().filter(|&&x| x == a).count())
            .collect::<Vec<_>>();
        let report = serde_json::json!({
            "samples": actions.len(),
            "teacher_action_counts": counts,
            "final_loss": stats.loss,
            "train_accuracy": stats.accuracy,
        });
        tracing::info!("behaviour cloning: {report}");
        checkpoint::write_atomic(&self.out.join("bc.json"), report.to_string().as_bytes())?;
        self.push_params()
    }

    /// Removes the resume sets other than `keep` (and the pre-`resume_dir` layout's files);
    /// a failure only costs disk space, so it is logged.
    fn remove_old_resume_sets(&self, keep: &Path) {
        let Ok(entries) = std::fs::read_dir(self.out.join("resume")) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p == keep {
                continue;
            }
            let removed = if p.is_dir() {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
            if let Err(err) = removed {
                tracing::warn!("removing the old resume set {}: {err}", p.display());
            }
        }
    }

    fn checkpoint(&mut self) -> Result<(), TrainError> {
        let arch = self.net.arch.clone();
        let values = self.net.values()?;
        let meta = serde_json::json!({
            "reward": self.config.reward.mix,
            "scenes": self.source(),
            "steps": self.state.steps,
            "updates": self.state.update,
            "run": self.out.display().to_string(),
        });
        // this update's resume set goes to a folder of its own; state.json, written last,
        // switches to it, and only then are older sets removed
        let name = format!("resume/update-{:06}", self.state.update);
        let resume = self.out.join(&name);
        checkpoint::save(&resume.join("policy"), &arch, &values, meta.clone())?;
        let names: Vec<String> = arch.params().into_iter().map(|p| p.name).collect();
        self.adam
            .save(&names, &resume.join("optimiser.safetensors"))?;
        let mut state = self.state.clone();
        state.optimiser_step = self.adam.step;
        state.log_lines = self.log.lines();
        state.resume_dir = name;
        checkpoint::write_atomic(
            &self.out.join("state.json"),
            serde_json::to_string_pretty(&state)
                .expect("state serialises")
                .as_bytes(),
        )?;
        self.state = state;
        self.remove_old_resume_sets(&resume);
        // the user-facing copy of the latest weights
        checkpoint::save(&self.out.join("policy"), &arch, &values, meta)?;
        Ok(())
    }

    /// Trains until `config.steps` or `stop`; checkpoints every `checkpoint_every` updates,
    /// at the end and on stop (completed updates only), then draws the curves.
    pub fn run(
        &mut self,
        stop: &AtomicBool,
        progress: &indicatif::ProgressBar,
    ) -> Result<TrainSummary, TrainError> {
        self.run_updates(stop, progress, None)
    }

    /// As [`Trainer::run`], but returns after at most `limit` more updates without an extra
    /// checkpoint (what a crash leaves: the run resumes from its last checkpoint).
    pub fn run_updates(
        &mut self,
        stop: &AtomicBool,
        progress: &indicatif::ProgressBar,
        limit: Option<u64>,
    ) -> Result<TrainSummary, TrainError> {
        let t0 = std::time::Instant::now();
        let c = self.config.clone();
        let updates = c.updates();
        progress.set_length(updates * c.batch() as u64);
        progress.set_position(self.state.steps);
        if c.bc.episodes > 0 && !self.state.bc_done && self.state.update == 0 {
            self.behaviour_cloning(progress)?;
            self.state.bc_done = true;
        }
        let mut interrupted = false;
        let end = limit.map_or(updates, |l| (self.state.update + l).min(updates));
        while self.state.update < end {
            if stop.load(Ordering::Relaxed) {
                interrupted = true;
                break;
            }
            let u = self.state.update;
            let tu = std::time::Instant::now();
            let with_terms = self.episode_rewards.due(u).any();
            // the environments run their episodes at once; a stop drops the partial rollout
            let episodes = self.on_every_env(|_| Job::Episodes {
                update: u,
                ks: 0..c.episodes_per_update as u64,
                teacher: None,
                with_terms,
            })?;
            progress.inc(episodes.len() as u64 * c.episode_steps as u64);
            if stop.load(Ordering::Relaxed) {
                interrupted = true;
                break;
            }
            let batch = assemble(&episodes, &c);
            let lr = if c.ppo.anneal_lr {
                c.ppo.learning_rate * (1.0 - u as f64 / updates as f64)
            } else {
                c.ppo.learning_rate
            };
            let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(c.seed, &[u, 0, 0, 4]));
            let tp = std::time::Instant::now();
            let stats = ppo::update(&self.net, &mut self.adam, &c.ppo, &batch, lr, &mut rng)?;
            self.push_params()?;
            self.state.update += 1;
            // frames: with decisions every few frames the batch holds fewer
            self.state.steps += episodes.len() as u64 * c.episode_steps as u64;
            self.state.episodes += episodes.len() as u64;
            let returns: Vec<f32> = episodes.iter().map(Episode::ret).collect();
            let entry = UpdateLog::new(
                &self.state,
                &returns,
                &episodes_terms(&episodes),
                &episodes_collisions(&episodes),
                &stats,
                log::Timing {
                    frames: episodes.len() * c.episode_steps as usize,
                    seconds: tu.elapsed().as_secs_f64(),
                    ppo_seconds: tp.elapsed().as_secs_f64(),
                },
            );
            progress.set_message(format!(
                "update {}/{updates}: return {:.3}, entropy {:.3}",
                self.state.update, entry.mean_return, entry.ppo.entropy
            ));
            self.log.append(&entry)?;
            if let Some(r) = &self.recorder {
                let rec = r.recording();
                let u = self.state.update as i64;
                rec.scalar("update", u, "train/mean_return", entry.mean_return as f64);
                rec.scalar("update", u, "train/entropy", entry.ppo.entropy as f64);
                rec.scalar("update", u, "train/approx_kl", entry.ppo.approx_kl as f64);
                rec.scalar("update", u, "train/value_loss", entry.ppo.value_loss as f64);
                rec.scalar("update", u, "train/steps", self.state.steps as f64);
            }
            self.history.push(entry);
            if self.state.update.is_multiple_of(c.checkpoint_every as u64)
                || self.state.update == updates
            {
                self.checkpoint()?;
            }
        }
        if interrupted && self.state.update > 0 {
            // the partial rollout is dropped; completed updates are kept
            self.checkpoint()?;
        }
        if let Err(e) = log::plot_curves(&self.out.join("curves.png"), &self.history) {
            tracing::warn!("curves: {e}");
        }
        Ok(TrainSummary {
            updates: self.state.update,
            steps: self.state.steps,
            episodes: self.state.episodes,
            interrupted,
            last_mean_return: self.history.last().map(|h| h.mean_return),
            seconds: t0.elapsed().as_secs_f64(),
        })
    }

    /// Returns of `episodes` episodes per environment by the learned policy with the
    /// current weights, choosing by `choice`, on the seeds of update index `update_tag`
    /// (pick one training never reaches).
    pub fn evaluate(
        &mut self,
        update_tag: u64,
        episodes: u64,
        choice: Choice,
    ) -> Result<Vec<f32>, TrainError> {
        self.returns_of(update_tag, episodes, choice, None)
    }

    /// [`Trainer::evaluate`] for seeded uniform primitives through the same loop and reward:
    /// the baseline a learned policy must beat.
    pub fn evaluate_random(
        &mut self,
        update_tag: u64,
        episodes: u64,
    ) -> Result<Vec<f32>, TrainError> {
        self.returns_of(
            update_tag,
            episodes,
            Choice::Sample,
            Some(Teacher::Random { tag: update_tag }),
        )
    }

    fn returns_of(
        &mut self,
        update_tag: u64,
        episodes: u64,
        choice: Choice,
        teacher: Option<Teacher>,
    ) -> Result<Vec<f32>, TrainError> {
        self.on_every_env(|_| Job::Choice(choice))?;
        let returns = self.on_every_env(|_| Job::Episodes {
            update: update_tag,
            ks: 0..episodes,
            teacher,
            with_terms: false,
        });
        self.on_every_env(|_| Job::Choice(Choice::Sample))?;
        Ok(returns?.iter().map(Episode::ret).collect())
    }
}

fn episodes_terms(eps: &[Episode]) -> Vec<EpisodeTerms> {
    eps.iter().map(|e| e.terms).collect()
}

fn episodes_collisions(eps: &[Episode]) -> Vec<u32> {
    eps.iter().map(|e| e.collisions).collect()
}

/// Flattens episodes into one batch with GAE per episode (each ends: nothing is
/// bootstrapped past its last step).
fn assemble(episodes: &[Episode], c: &TrainConfig) -> Batch {
    let mut b = Batch::default();
    for ep in episodes {
        let n = ep.steps.len();
        if n == 0 {
            continue;
        }
        let mut ends = vec![false; n];
        ends[n - 1] = true;
        let (adv, ret) = ppo::gae(
            &ep.rewards,
            &ep.steps.values,
            &ends,
            0.0,
            c.ppo.gamma,
            c.ppo.gae_lambda,
        );
        b.steps.extend(&ep.steps);
        b.advantages.extend(adv);
        b.returns.extend(ret);
    }
    debug_assert_eq!(b.steps.features.len(), b.steps.len() * FEATURES);
    b
}
