//! The fixed-rate onboard loop: capture → policy inference → reward/keyframe → publish,
//! generic over the iceoryx2 service type (`ipc` between processes, `local` in one).
//!
//! A tick does bounded work only and never blocks: it takes the newest frame if there is one,
//! decides only when the running primitive is done, and scores the frame.

use crate::clock::Clock;
use crate::policy::Policy;
use crate::reward::keyframe::{Score, Scorer};
use crate::stats::StageHistograms;
use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use thiserror::Error;
use vantage_sim_bridge::wire::*;

#[derive(Debug, Error)]
pub enum LoopError {
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error("iceoryx2: {0}")]
    Port(String),
}

fn port<E: std::fmt::Debug>(e: E) -> LoopError {
    LoopError::Port(format!("{e:?}"))
}

/// Counters of one run.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct LoopCounters {
    pub ticks: u64,
    pub frames: u64,
    /// Ticks without a new frame.
    pub stale_ticks: u64,
    /// Frames refused at the boundary (bad header, size, format or pose).
    pub rejected_frames: u64,
    /// Frames whose timestamp went backwards.
    pub backwards_frames: u64,
    pub actions: u64,
    pub keyframes: u64,
    pub collisions: u64,
    pub scorer_errors: u64,
}

/// What one tick did, for the caller (demo report, training).
#[derive(Debug, Clone, Copy, Default)]
pub struct TickOutcome {
    pub frame: Option<u64>,
    pub pose: Option<Pose>,
    pub action: Option<Primitive>,
    pub score: Option<Score>,
}

pub struct OnboardLoop<S: Service> {
    frames: iceoryx2::port::subscriber::Subscriber<S, [u8], FrameHeader>,
    results: iceoryx2::port::subscriber::Subscriber<S, StepResult, ()>,
    actions: iceoryx2::port::publisher::Publisher<S, Action, ()>,
    pub policy: Box<dyn Policy>,
    pub scorer: Box<dyn Scorer>,
    pub counters: LoopCounters,
    pub histograms: StageHistograms,
    /// Action time-to-live (deadman), nanoseconds.
    pub action_ttl_ns: u64,
    action_sequence: u64,
    /// The action sent and not yet reported done.
    pending: Option<u64>,
    last_collided: bool,
    last_frame_sequence: u64,
    last_timestamp_ns: u64,
    _node: Node<S>,
}

impl<S: Service> OnboardLoop<S> {
    pub fn new(
        names: &ServiceNames,
        policy: Box<dyn Policy>,
        scorer: Box<dyn Scorer>,
    ) -> Result<Self, LoopError> {
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<S>()
            .map_err(port)?;
        cleanup_dead_nodes(&node);
        let frames = open_frame_service(&node, &names.frames)?
            .subscriber_builder()
            .create()
            .map_err(port)?;
        let results = open_step_result_service(&node, &names.step_results)?
            .subscriber_builder()
            .create()
            .map_err(port)?;
        let actions = open_action_service(&node, &names.actions)?
            .publisher_builder()
            .create()
            .map_err(port)?;
        Ok(OnboardLoop {
            frames,
            results,
            actions,
            policy,
            scorer,
            counters: LoopCounters::default(),
            histograms: StageHistograms::new(),
            action_ttl_ns: 1_000_000_000,
            action_sequence: 0,
            pending: None,
            last_collided: false,
            last_frame_sequence: 0,
            last_timestamp_ns: 0,
            _node: node,
        })
    }

    /// Publishes `stop` (on shutdown, or when the camera source is gone).
    pub fn publish_stop<C: Clock>(&mut self, clock: &C) -> Result<(), LoopError> {
        self.action_sequence += 1;
        let a = Action::new(
            self.action_sequence,
            Primitive::Stop,
            self.last_frame_sequence,
            clock.now_ns(),
        );
        self.actions.send_copy(a).map_err(port)?;
        self.pending = None;
        Ok(())
    }

    /// One tick. `on_frame` sees each accepted frame (the demo copies keyframes out; it must
    /// be bounded too).
    pub fn tick<C: Clock>(
        &mut self,
        clock: &C,
        mut on_frame: impl FnMut(&FrameView, &Score),
    ) -> Result<TickOutcome, LoopError> {
        let t0 = clock.now_ns();
        self.counters.ticks += 1;
        let mut out = TickOutcome::default();

        // step results: is the running primitive done?
        while let Some(r) = self.results.receive().map_err(port)? {
            let r = *r.payload();
            if Some(r.action_sequence) == self.pending {
                if r.collided != 0 {
                    self.last_collided = true;
                }
                // in progress: keep holding; anything else ends the primitive
                if MotionState::try_from(r.motion_state) != Ok(MotionState::InProgress) {
                    self.pending = None;
                    self.counters.collisions += (r.collided != 0) as u64;
                }
            }
        }

        // capture: the newest frame; older ones are dropped unread
        let mut newest = None;
        while let Some(sample) = self.frames.receive().map_err(port)? {
            newest = Some(sample);
        }
        let t_capture = clock.now_ns();
        self.histograms.record(0, t_capture - t0);
        let Some(sample) = newest else {
            self.counters.stale_ticks += 1;
            self.histograms.record(4, clock.now_ns() - t0);
            return Ok(out);
        };
        let header = sample.user_header();
        let frame = match FrameView::new(header, sample.payload()) {
            Ok(f) => f,
            Err(e) => {
                self.counters.rejected_frames += 1;
                tracing::warn!("frame {} rejected: {e}", header.sequence);
                return Ok(out);
            }
        };
        if header.capture_timestamp_ns < self.last_timestamp_ns {
            self.counters.backwards_frames += 1;
            return Ok(out);
        }
        if header.sequence == self.last_frame_sequence {
            self.counters.stale_ticks += 1;
            return Ok(out);
        }
        self.last_timestamp_ns = header.capture_timestamp_ns;
        self.last_frame_sequence = header.sequence;
        self.counters.frames += 1;
        out.frame = Some(header.sequence);
        out.pose = Some(header.world_from_camera);

        // inference: only when the previous primitive is done (real-time), otherwise hold
        let t_inf = clock.now_ns();
        if self.pending.is_none() {
            let primitive = self.policy.decide(&frame, self.last_collided);
            self.last_collided = false;
            self.action_sequence += 1;
            let mut a = Action::new(
                self.action_sequence,
                primitive,
                header.sequence,
                clock.now_ns(),
            );
            a.time_to_live_ns = self.action_ttl_ns;
            self.actions.send_copy(a).map_err(port)?;
            self.pending = Some(self.action_sequence);
            self.counters.actions += 1;
            out.action = Some(primitive);
            let sent = clock.now_ns();
            if clock.domain() as u32 == header.clock_domain {
                self.histograms
                    .record(5, sent.saturating_sub(header.capture_timestamp_ns));
            }
        }
        let t_reward = clock.now_ns();
        self.histograms.record(1, t_reward - t_inf);

        // reward / keyframe
        match self.scorer.score(&frame) {
            Ok(score) => {
                self.counters.keyframes += score.keyframe as u64;
                on_frame(&frame, &score);
                out.score = Some(score);
            }
            Err(e) => {
                self.counters.scorer_errors += 1;
                tracing::warn!("scorer: {e}");
            }
        }
        let t_publish = clock.now_ns();
        self.histograms.record(2, t_publish - t_reward);
        // publish: keyframes and telemetry go to the mapper with the mapper issue; the action
        // was already sent as soon as it was decided
        self.histograms.record(3, clock.now_ns() - t_publish);
        self.histograms.record(4, clock.now_ns() - t0);
        Ok(out)
    }
}
