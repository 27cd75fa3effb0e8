//! A training environment: the onboard loop and the simulator it drives, either embedded
//! (a [`BridgeServer`] over `local::Service`, stepped by the trainer after each tick) or a
//! bridge in another process (over `ipc`: episodes reset through the control service, each
//! tick waits for the frame that answers the last action). The trainer sees one interface:
//! a tick that consumed a frame, the learned policy, and the ground truth for the episode's
//! end.

use super::TrainError;
use crate::bridge_driver::{BridgeDriver, HELD_OUT_MIN_DISTANCE_M, TICK_NS};
use crate::episode::terms::GroundTruth;
use iceoryx2::prelude::*;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use vantage_runtime::agents::learned::LearnedPolicy;
use vantage_runtime::clock::{Clock, SimClock};
use vantage_runtime::onboard::{OnboardLoop, TickOutcome};
use vantage_runtime::reward::Score;
use vantage_sim_bridge::control::SimControl;
use vantage_sim_bridge::server::BridgeServer;
use vantage_sim_bridge::sim::render::Gpu;
use vantage_sim_bridge::sim::{SceneSource, SimConfig, SimError, Simulator};
use vantage_sim_bridge::wire::{FrameView, Pose};

/// Idle simulators kept for reuse. Each holds its scene and renderer (on lavapipe about
/// 450 MB of host memory): keeping every scene of a 64-scene training set grew a run past
/// 23 GB, so the least recently idled ones beyond this many are dropped.
pub const MAX_IDLE_SIMULATORS: usize = 8;

/// The embedded simulators, shared by the environments: switching an environment's scene
/// keeps the old simulator (its scene loaded, its renderer set up) for the next episode
/// there, up to [`MAX_IDLE_SIMULATORS`]. Only the idle set is locked; a simulator is built
/// outside the lock.
pub struct Simulators {
    gpu: Arc<Gpu>,
    scenes: Vec<SceneSource>,
    config: SimConfig,
    /// Oldest first.
    idle: Mutex<VecDeque<(usize, Simulator)>>,
}

impl Simulators {
    pub fn new(gpu: Arc<Gpu>, scenes: Vec<SceneSource>, config: SimConfig) -> Self {
        Simulators {
            gpu,
            scenes,
            config,
            idle: Mutex::new(VecDeque::new()),
        }
    }

    /// Scenes to choose from (at least one).
    pub fn scene_count(&self) -> usize {
        self.scenes.len()
    }

    fn idle(&self) -> std::sync::MutexGuard<'_, VecDeque<(usize, Simulator)>> {
        self.idle
            .lock()
            .expect("no worker panicked holding the simulators")
    }

    /// A simulator of `scene`: an idle one, or a new one.
    pub fn take(&self, scene: usize) -> Result<Simulator, SimError> {
        let idle = {
            let mut idle = self.idle();
            let at = idle.iter().position(|(s, _)| *s == scene);
            at.and_then(|i| idle.remove(i))
        };
        match idle {
            Some((_, sim)) => Ok(sim),
            None => Simulator::with_gpu(self.gpu.clone(), &self.scenes[scene], self.config, 0),
        }
    }

    /// Keeps `sim` (of `scene`) for whichever environment needs that scene next.
    fn put(&self, scene: usize, sim: Simulator) {
        let dropped = {
            let mut idle = self.idle();
            idle.push_back((scene, sim));
            (idle.len() > MAX_IDLE_SIMULATORS).then(|| idle.pop_front())
        };
        // dropped outside the lock: tearing down a renderer takes a while
        drop(dropped);
    }

    /// Simulators kept idle now.
    pub fn idle_count(&self) -> usize {
        self.idle().len()
    }
}

/// The embedded simulator behind a lock-step bridge, in this process.
pub struct Embedded {
    pub server: BridgeServer<local::Service>,
    pub lp: OnboardLoop<local::Service>,
    /// The scene the simulator holds.
    pub scene: usize,
}

impl Embedded {
    /// Resets to the seeded start of a new episode in `scene`, switching simulators when
    /// the scene changes.
    pub fn new_episode(
        &mut self,
        sims: &Simulators,
        scene: usize,
        seed: u64,
        now_ns: u64,
    ) -> Result<(), TrainError> {
        let replacement = match self.scene == scene {
            true => None,
            false => Some(sims.take(scene)?),
        };
        if let Some(old) = self.server.new_episode(replacement, seed, now_ns)? {
            sims.put(self.scene, old);
        }
        self.scene = scene;
        Ok(())
    }
}

/// Boxed: each holds a loop's ports (kilobytes), moved once when made.
pub enum Env {
    Embedded(Box<Embedded>),
    /// A lock-step bridge in another process: `vantage sim` or the Python bridge.
    External(Box<BridgeDriver>),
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
        on_frame: impl FnMut(&FrameView, &Score),
    ) -> Result<TickOutcome, TrainError> {
        let out = match self {
            Env::Embedded(e) => {
                let out = e.lp.tick(clock, on_frame)?;
                e.server.step_lock_step(clock.now_ns())?;
                out
            }
            Env::External(e) => e.tick(clock, on_frame)?,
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
    fn held_out_poses(&mut self, n: usize, seed: u64, start: &Pose) -> Result<Vec<Pose>, String> {
        let views = self
            .control
            .held_out_views(n, seed, start, HELD_OUT_MIN_DISTANCE_M, self.timeout)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn idle_simulators_are_bounded_and_the_latest_are_kept() {
        let scenes: Vec<SceneSource> = (0..MAX_IDLE_SIMULATORS as u64 + 3)
            .map(SceneSource::Procedural)
            .collect();
        let sims = Simulators::new(
            vantage_testkit::gpu(),
            scenes.clone(),
            SimConfig::sized(16, 16),
        );
        for scene in 0..scenes.len() {
            let sim = sims.take(scene).unwrap();
            sims.put(scene, sim);
            assert!(sims.idle_count() <= MAX_IDLE_SIMULATORS);
        }
        assert_eq!(sims.idle_count(), MAX_IDLE_SIMULATORS);
        // the oldest went; the newest is reused, not rebuilt
        let idle = sims.idle();
        assert!(idle.iter().all(|(s, _)| *s >= 3));
        assert_eq!(idle.back().map(|(s, _)| *s), Some(scenes.len() - 1));
    }
}
