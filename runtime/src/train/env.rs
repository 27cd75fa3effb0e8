//! A training environment: the onboard loop and the simulator it drives, either embedded
//! (a [`BridgeServer`] over `local::Service`, stepped by the trainer after each tick) or a
//! bridge in another process (over `ipc`: episodes reset through the control service, each
//! tick waits for the frame that answers the last action). The trainer sees one interface:
//! a tick that consumed a frame, the learned policy, and the ground truth for the episode's
//! end.

use super::episode_rewards::GroundTruth;
use super::TrainError;
use crate::clock::{Clock, SimClock};
use crate::eval::external::{Timeouts, HELD_OUT_MIN_DISTANCE_M};
use crate::onboard::{OnboardLoop, TickOutcome};
use crate::policy::learned::LearnedPolicy;
use crate::reward::Score;
use iceoryx2::prelude::*;
use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};
use vantage_sim_bridge::control::SimControl;
use vantage_sim_bridge::server::BridgeServer;
use vantage_sim_bridge::sim::render::Gpu;
use vantage_sim_bridge::sim::{SceneSource, SimConfig, SimError, Simulator};
use vantage_sim_bridge::wire::{ClockDomain, FrameView, Pose, ServiceNames};

/// Virtual time per tick (the 10 Hz of the lock-step drivers).
pub const TICK_NS: u64 = 100_000_000;

/// The embedded simulators not in use, by scene: switching an environment's scene keeps
/// the old simulator (its scene loaded, its renderer set up) for the next episode there.
pub struct Simulators {
    gpu: Arc<Gpu>,
    scenes: Vec<SceneSource>,
    config: SimConfig,
    idle: HashMap<usize, Simulator>,
}

impl Simulators {
    pub fn new(gpu: Arc<Gpu>, scenes: Vec<SceneSource>, config: SimConfig) -> Self {
        Simulators {
            gpu,
            scenes,
            config,
            idle: HashMap::new(),
        }
    }

    /// Scenes to choose from (at least one).
    pub fn scene_count(&self) -> usize {
        self.scenes.len()
    }

    /// A simulator of `scene`: an idle one, or a new one.
    pub fn take(&mut self, scene: usize) -> Result<Simulator, SimError> {
        match self.idle.remove(&scene) {
            Some(sim) => Ok(sim),
            None => Simulator::with_gpu(self.gpu.clone(), &self.scenes[scene], self.config, 0),
        }
    }
}

/// The embedded simulator behind a lock-step bridge, in this process.
pub struct Embedded {
    pub server: BridgeServer<local::Service>,
    pub lp: OnboardLoop<local::Service>,
    /// The scene the simulator holds (`None` before the first episode).
    pub scene: Option<usize>,
}

impl Embedded {
    /// Resets to the seeded start of a new episode in `scene`, switching simulators when
    /// the scene changes.
    pub fn new_episode(
        &mut self,
        sims: &mut Simulators,
        scene: usize,
        seed: u64,
        now_ns: u64,
    ) -> Result<(), TrainError> {
        let replacement = match self.scene == Some(scene) {
            true => None,
            false => Some(sims.take(scene)?),
        };
        if let Some(old) = self.server.new_episode(replacement, seed, now_ns)? {
            if let Some(s) = self.scene {
                sims.idle.insert(s, old);
            }
        }
        self.scene = Some(scene);
        Ok(())
    }
}

/// A lock-step bridge in another process: `vantage sim` or the Python bridge.
pub struct External {
    pub control: SimControl<ipc::Service>,
    pub lp: OnboardLoop<ipc::Service>,
    pub names: ServiceNames,
    pub timeouts: Timeouts,
    /// The episode the bridge runs for us (`None` before the first).
    episode: Option<u64>,
}

impl External {
    pub fn new(control: SimControl<ipc::Service>, lp: OnboardLoop<ipc::Service>) -> Self {
        let names = lp.names().clone();
        External {
            control,
            lp,
            names,
            timeouts: Timeouts::default(),
            episode: None,
        }
    }

    /// Resets the bridge to the seeded start of a new episode (the first call may wait for
    /// the bridge to start).
    pub fn new_episode(&mut self, seed: u64) -> Result<(), TrainError> {
        let timeout = match self.episode {
            None => self.timeouts.first,
            Some(_) => self.timeouts.step,
        };
        let started = self
            .control
            .new_episode(seed, timeout)
            .map_err(|e| TrainError::External(e.to_string()))?;
        self.episode = Some(started.episode_id);
        Ok(())
    }
}

/// Boxed: each holds a loop's ports (kilobytes), moved once when made.
pub enum Env {
    Embedded(Box<Embedded>),
    External(Box<External>),
}

impl Env {
    pub fn learned(&mut self) -> &mut LearnedPolicy {
        let policy = match self {
            Env::Embedded(e) => &mut e.lp.policy,
            Env::External(e) => &mut e.lp.policy,
        };
        policy
            .as_any_mut()
            .and_then(|a| a.downcast_mut::<LearnedPolicy>())
            .expect("training environments run the learned policy")
    }

    /// One step of the episode: a loop tick that consumed a frame (the episode's first, or
    /// the one answering the last action), then the simulator answers the action it sent;
    /// the virtual clock advances by one tick.
    pub fn tick(
        &mut self,
        clock: &mut SimClock,
        mut on_frame: impl FnMut(&FrameView, &Score),
    ) -> Result<TickOutcome, TrainError> {
        let out = match self {
            Env::Embedded(e) => {
                let out = e.lp.tick(clock, on_frame)?;
                e.server.step_lock_step(clock.now_ns())?;
                out
            }
            Env::External(e) => {
                let episode = e.episode.expect("an episode was started");
                let deadline = Instant::now() + e.timeouts.step;
                let mut real_time = false;
                loop {
                    let out = e.lp.tick(clock, |frame, score| {
                        real_time |= frame.header.clock_domain != ClockDomain::Virtual as u32;
                        on_frame(frame, score)
                    })?;
                    if real_time {
                        // frames would not answer actions one for one: rewards and
                        // samples would depend on timing
                        return Err(TrainError::External(format!(
                            "{:?} is served in real time; training needs a lock-step \
                             bridge (`vantage sim --mode lock-step` or `python -m \
                             vantage_bridge --lock-step`)",
                            e.names.frames
                        )));
                    }
                    if out.frame.is_some() {
                        if out.episode != episode {
                            return Err(TrainError::External(format!(
                                "{:?}: a frame of episode {} arrived during episode \
                                 {episode}: is another driver using this bridge?",
                                e.names.frames, out.episode
                            )));
                        }
                        break out;
                    }
                    if Instant::now() > deadline {
                        return Err(TrainError::External(format!(
                            "no frame on {:?} within {} s: is the bridge still serving in \
                             lock-step, at {}×{}? (loop: {:?})",
                            e.names.frames,
                            e.timeouts.step.as_secs_f64(),
                            e.lp.settings.expect_size.map_or(0, |s| s.0),
                            e.lp.settings.expect_size.map_or(0, |s| s.1),
                            e.lp.counters
                        )));
                    }
                    std::thread::sleep(Duration::from_micros(500));
                }
            }
        };
        clock.advance(TICK_NS);
        Ok(out)
    }

    /// The ground truth of the scene the episode ran in.
    pub fn ground_truth(&mut self) -> Box<dyn GroundTruth + '_> {
        match self {
            Env::Embedded(e) => Box::new(&e.server.sim),
            Env::External(e) => Box::new(BridgeTruth {
                control: &mut e.control,
                timeout: e.timeouts.step,
                views: Vec::new(),
            }),
        }
    }
}

/// Ground truth a bridge renders on request. It shares no free-space map, so it draws the
/// held-out poses itself (seeded navigable poses away from the start, as `vantage eval
/// --external` scores) and the views drawn are kept as their ground truth.
struct BridgeTruth<'a> {
    control: &'a mut SimControl<ipc::Service>,
    timeout: Duration,
    views: Vec<(Pose, Vec<u8>)>,
}

impl GroundTruth for BridgeTruth<'_> {
    fn held_out_poses(
        &mut self,
        count: usize,
        seed: u64,
        start: &Pose,
    ) -> Result<Vec<Pose>, String> {
        let views = self
            .control
            .held_out_views(count, seed, start, HELD_OUT_MIN_DISTANCE_M, self.timeout)
            .map_err(|e| e.to_string())?;
        self.views = views
            .into_iter()
            .map(|v| (v.header.world_from_camera, v.rgb))
            .collect();
        Ok(self.views.iter().map(|(p, _)| *p).collect())
    }

    fn render(&mut self, world_from_camera: &Pose) -> Result<Vec<u8>, String> {
        if let Some((_, rgb)) = self.views.iter().find(|(p, _)| p == world_from_camera) {
            return Ok(rgb.clone());
        }
        self.control
            .render_at(*world_from_camera, self.timeout)
            .map(|v| v.rgb)
            .map_err(|e| e.to_string())
    }
}
