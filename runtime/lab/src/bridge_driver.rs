//! Driving a lock-step simulator bridge in another process — `vantage sim --mode lock-step`
//! or the Python bridge serving Habitat-Sim — over `ipc`: episodes reset through the control
//! service, and each step waits for the frame that answers the last action. What `vantage
//! eval --external` and `vantage train --external` both stand on.

use iceoryx2::prelude::*;
use std::time::{Duration, Instant};
use thiserror::Error;
use vantage_runtime::agents::Policy;
use vantage_runtime::clock::SimClock;
use vantage_runtime::onboard::{LoopError, LoopSettings, OnboardLoop, TickOutcome};
use vantage_runtime::reward::{Score, Scorer};
use vantage_sim_bridge::control::{ControlError, SimControl};
use vantage_sim_bridge::wire::{ClockDomain, FrameView, ServiceNames};

/// Virtual time per step (the 10 Hz of the lock-step drivers).
pub const TICK_NS: u64 = 100_000_000;

/// Training's held-out views are drawn at least this far from the start, embedded or from a
/// bridge (evaluation reads its `held_out_min_distance_m`, 1 m by default).
pub const HELD_OUT_MIN_DISTANCE_M: f32 = 1.0;

/// How long one answer of the bridge may take (a Python bridge's first one included).
#[derive(Debug, Clone, Copy)]
pub struct Timeouts {
    pub first: Duration,
    pub step: Duration,
}

impl Default for Timeouts {
    fn default() -> Self {
        Timeouts {
            first: Duration::from_secs(60),
            step: Duration::from_secs(10),
        }
    }
}

#[derive(Debug, Error)]
pub enum DriverError {
    #[error(transparent)]
    Control(#[from] ControlError),
    #[error(transparent)]
    Loop(#[from] LoopError),
    /// The bridge's frames are not what a lock-step driver can use.
    #[error("{0}")]
    Frames(String),
}

/// The loop and the control client of one bridge.
pub struct BridgeDriver {
    pub control: SimControl<ipc::Service>,
    pub lp: OnboardLoop<ipc::Service>,
    pub timeouts: Timeouts,
    /// The episode the bridge runs for us (`None` before the first).
    episode: Option<u64>,
}

impl BridgeDriver {
    /// Opens the services of the bridge serving `names` (it need not be up yet).
    pub fn new(
        names: &ServiceNames,
        policy: Box<dyn Policy>,
        scorer: Box<dyn Scorer>,
        settings: LoopSettings,
        timeouts: Timeouts,
    ) -> Result<Self, DriverError> {
        let mut lp = OnboardLoop::new(names, policy, scorer, settings)?;
        lp.start_lock_step()?;
        Ok(BridgeDriver {
            control: SimControl::new(names)?,
            lp,
            timeouts,
            episode: None,
        })
    }

    /// Resets the bridge to the seeded start of a new episode (the first call may wait for
    /// the bridge to start).
    pub fn new_episode(&mut self, seed: u64) -> Result<(), DriverError> {
        let timeout = match self.episode {
            None => self.timeouts.first,
            Some(_) => self.timeouts.step,
        };
        self.episode = Some(self.control.new_episode(seed, timeout)?.episode_id);
        Ok(())
    }

    /// Loop ticks until one consumes a frame of the running episode: its first, or the one
    /// answering the last action. The caller advances the clock.
    pub fn tick(
        &mut self,
        clock: &SimClock,
        mut on_frame: impl FnMut(&FrameView, &Score),
    ) -> Result<TickOutcome, DriverError> {
        let episode = self.episode.expect("an episode was started");
        let deadline = Instant::now() + self.timeouts.step;
        let mut real_time = false;
        loop {
            let out = self.lp.tick(clock, |frame, score| {
                real_time |= frame.header.clock_domain != ClockDomain::Virtual as u32;
                on_frame(frame, score)
            })?;
            let frames = &self.lp.names().frames;
            if real_time {
                // frames would not answer actions one for one: what the agent captures
                // would depend on timing
                return Err(DriverError::Frames(format!(
                    "{frames:?} is served in real time; this needs a lock-step bridge \
                     (`vantage sim --mode lock-step` or `python -m vantage_bridge --lock-step`)"
                )));
            }
            if out.frame.is_some() {
                if out.episode != episode {
                    return Err(DriverError::Frames(format!(
                        "{frames:?}: a frame of episode {} arrived during episode {episode}: \
                         is another driver using this bridge?",
                        out.episode
                    )));
                }
                return Ok(out);
            }
            if Instant::now() > deadline {
                let (w, h) = self.lp.settings.expect_size.unwrap_or_default();
                return Err(DriverError::Frames(format!(
                    "no frame on {frames:?} within {} s: is the bridge serving in lock-step \
                     (`vantage sim --mode lock-step` or `python -m vantage_bridge \
                     --lock-step`) at {w}×{h}? (loop: {:?})",
                    self.timeouts.step.as_secs_f64(),
                    self.lp.counters
                )));
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }
}
