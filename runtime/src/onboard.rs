//! The fixed-rate onboard loop: capture → policy inference → reward/keyframe → publish,
//! generic over the iceoryx2 service type (`ipc` between processes, `local` in one).
//!
//! A tick does bounded work only and never blocks: it takes the newest frame if there is one,
//! decides only when the running primitive is done, scores the frame, copies keyframes into
//! the mapper's service (safe overflow: a slow mapper loses its oldest) and sends telemetry.
//! Everything it touches is allocated in [`OnboardLoop::new`] or during warm-up.

use crate::agents::Policy;
use crate::alloc_probe;
use crate::clock::{Clock, FixedRate, FrameEvents, Wake};
use crate::reward::{Score, Scorer};
use crate::stats::{Stage, StageHistograms};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use iceoryx2::service::Service;
use thiserror::Error;
use vantage_sim_bridge::node::{node, port, publisher, subscriber, PortError};
use vantage_sim_bridge::wire::*;

#[derive(Debug, Error)]
pub enum LoopError {
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error(transparent)]
    Policy(#[from] vantage_policy::PolicyError),
    #[error(transparent)]
    Port(#[from] PortError),
    /// The mapper thread beside the loop could not start, or died.
    #[error("mapper: {0}")]
    Mapper(String),
    #[error("the per-step reward: {0}")]
    Reward(#[from] crate::reward::RewardError),
    #[error("no camera source publishes on {service:?} (waited {waited_s:.1} s): start the robot's camera driver or `vantage sim --prefix <prefix>`, check that both use the same service prefix, or set `source.on_missing = \"wait\"`")]
    SourceAbsent { service: String, waited_s: f64 },
    /// `tick` outside `start` … `stop`: a driver that skipped the lifecycle.
    #[error("the loop on {service:?} is {state:?}: call `start` before ticking, and tick no more after `stop`")]
    NotRunning { service: String, state: Lifecycle },
}

/// Where a loop is in its lifecycle: new → start → ticks → stop, as a copper-rs task.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lifecycle {
    New,
    Running,
    Stopped,
}

/// Logs the 1st, 2nd, 4th, 8th… occurrence only: a flood of bad input must not turn the
/// tick into a stream of log writes (counters and telemetry carry the full count).
fn sparse(count: u64) -> bool {
    count.is_power_of_two()
}

/// Loop settings that are not the policy's or the scorer's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopSettings {
    /// Action time-to-live (deadman on the motion side), nanoseconds.
    pub action_ttl_ns: u64,
    /// Without a new frame for this long the source counts as lost: the loop publishes
    /// `stop` once and accepts the next frame from any source as a new stream.
    pub source_timeout_ns: u64,
    /// Frames of any other size are rejected; `None` accepts any size.
    pub expect_size: Option<(u32, u32)>,
    /// Keyframe payload bytes to preallocate in shared memory (larger frames grow it once).
    pub keyframe_slot_bytes: usize,
}

impl Default for LoopSettings {
    fn default() -> Self {
        LoopSettings {
            action_ttl_ns: 1_000_000_000,
            source_timeout_ns: 1_000_000_000,
            expect_size: None,
            keyframe_slot_bytes: frame_layout(256, 256, true).0,
        }
    }
}

impl LoopSettings {
    /// A lock-step driver's loop (training, evaluation, tests): the driver steps the source,
    /// so no deadman and no source timeout; frames of exactly `width × height` with depth.
    pub fn lock_step(width: u32, height: u32) -> Self {
        LoopSettings {
            action_ttl_ns: 0,
            source_timeout_ns: u64::MAX,
            expect_size: Some((width, height)),
            keyframe_slot_bytes: frame_layout(width, height, true).0,
        }
    }
}

/// Counters of one run.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct LoopCounters {
    pub ticks: u64,
    pub frames: u64,
    /// Ticks without a new frame.
    pub stale_ticks: u64,
    /// Frames refused at the boundary (bad header, size, format, pose or timestamp);
    /// every queued frame is checked, so one followed by a good frame is counted too.
    pub rejected_frames: u64,
    /// `rejected_frames` by reason.
    pub rejections: Rejections,
    /// Good frames passed over unread because a newer one was queued behind them.
    pub skipped_frames: u64,
    /// Step results refused (another protocol version, an unknown motion state).
    pub rejected_step_results: u64,
    /// Times the source went silent for longer than the source timeout.
    pub source_losses: u64,
    pub actions: u64,
    /// Actions still in flight when a newer frame arrived (real-time: the tick held).
    pub held_ticks: u64,
    /// Ticks started by the camera's frame event, and by the period timer (a stale tick,
    /// or a source that never signals); set by [`OnboardLoop::run_tick`].
    pub frame_wakes: u64,
    pub timer_wakes: u64,
    /// Decisions on a frame that found the agent ready: no primitive running, or one that
    /// had ended when the frame was captured. The rest waited for a primitive to end.
    pub ready_decisions: u64,
    pub keyframes: u64,
    /// Keyframes the loop could not hand to the keyframe service (should stay 0).
    pub keyframe_publish_failures: u64,
    pub collisions: u64,
    pub scorer_errors: u64,
    /// Ticks paced late by the fixed-rate scheduler (set by [`OnboardLoop::run_tick`]).
    pub deadline_misses: u64,
    pub worst_overrun_ns: u64,
    /// C heap allocations (malloc family) per stage — capture, inference, reward,
    /// publish — when the `vantage-malloc-count` interposer is preloaded.
    pub c_allocs: Option<[u64; 4]>,
}

/// Frames refused at the boundary, by reason; the fields sum to `rejected_frames`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Rejections {
    /// Another protocol version.
    pub version: u64,
    /// An enum field this build does not know (clock, pixel or depth format, pose quality).
    pub unknown_field: u64,
    /// A pose with NaN or infinity, or a rotation that is not a unit quaternion.
    pub pose: u64,
    /// Focal lengths or a principal point no camera has ([`WireError::BadIntrinsics`]).
    pub intrinsics: u64,
    /// An empty image, or a payload too short for its planes (or planes that overlap).
    pub payload: u64,
    /// Another size than the loop is configured for.
    pub size: u64,
    /// A capture time before the last accepted frame's.
    pub backwards: u64,
}

impl Rejections {
    fn count(&mut self, e: &WireError) {
        *match e {
            WireError::Version { .. } => &mut self.version,
            WireError::UnknownEnum { .. } => &mut self.unknown_field,
            WireError::NonFinitePose | WireError::NonUnitRotation { .. } => &mut self.pose,
            WireError::BadIntrinsics { .. } => &mut self.intrinsics,
            WireError::EmptyImage
            | WireError::PayloadTooShort { .. }
            | WireError::DepthOverlapsColour { .. }
            | WireError::DepthMisaligned { .. } => &mut self.payload,
        } += 1;
    }

    pub fn total(&self) -> u64 {
        self.version
            + self.unknown_field
            + self.pose
            + self.intrinsics
            + self.payload
            + self.size
            + self.backwards
    }
}

/// The action a frame answers, which that frame's reward is credited to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Credit {
    pub action_sequence: u64,
    pub primitive: Primitive,
}

/// What one tick did, for the caller (demo report, training, the viewer's tap).
#[derive(Debug, Clone, Copy, Default)]
pub struct TickOutcome {
    pub frame: Option<u64>,
    pub episode: u64,
    pub pose: Option<Pose>,
    /// The action decided (and sent) this tick, and its sequence number.
    pub action: Option<Primitive>,
    pub action_sequence: u64,
    pub score: Option<Score>,
    /// Who `score.reward` belongs to: the action that produced this frame, not `action`.
    pub credit: Option<Credit>,
    /// The step result of the answered action reported a collision.
    pub collided: bool,
    pub keyframe_index: Option<u64>,
    /// This tick's telemetry record (stage times, flags, counters), as sent.
    pub telemetry: Telemetry,
}

/// Frames accepted without one frame event before the loop warns that the source never
/// signals.
const UNSIGNALLED_FRAMES: u64 = 20;

/// The camera's frame notifications through iceoryx2. Under a virtual clock nothing blocks
/// (it would wait in real time): what is already signalled counts, then the pacer steps on.
struct Signalled<'a, S: Service>(&'a iceoryx2::port::listener::Listener<S>);

impl<C: Clock, S: Service> FrameEvents<C> for Signalled<'_, S> {
    fn discard(&mut self, _now_ns: u64) {
        let _ = self.0.try_wait(|_| {});
    }

    fn wait_until(&mut self, clock: &mut C, deadline_ns: u64) -> bool {
        if self.0.try_wait(|_| {}).is_ok_and(|n| n > 0) {
            return true;
        }
        if clock.domain() != ClockDomain::Monotonic {
            return false;
        }
        loop {
            let now = clock.now_ns();
            if now >= deadline_ns {
                return false;
            }
            let left = std::time::Duration::from_nanos(deadline_ns - now);
            match self.0.timed_wait(|_| {}, left) {
                Ok(n) if n > 0 => return true,
                // timed out, or woke without an event: look at the time again
                Ok(_) => {}
                // a broken listener: the period timer takes over
                Err(_) => return false,
            }
        }
    }
}

/// Actions remembered for crediting rewards (lock-step needs 1; real-time a few).
const SENT_ACTIONS: usize = 32;

type FrameSub<S> = iceoryx2::port::subscriber::Subscriber<S, [u8], FrameHeader>;

pub struct OnboardLoop<S: Service> {
    frame_service: FrameService<S>,
    frames: FrameSub<S>,
    /// The camera's frame notifications ([`OnboardLoop::run_tick`] starts the tick on one).
    frame_event: iceoryx2::port::listener::Listener<S>,
    /// The "frames but no frame events" warning was given.
    warned_unsignalled: bool,
    results: iceoryx2::port::subscriber::Subscriber<S, StepResult, ()>,
    actions: iceoryx2::port::publisher::Publisher<S, Action, ()>,
    keyframes: iceoryx2::port::publisher::Publisher<S, [u8], KeyframeHeader>,
    keyframe_event: iceoryx2::port::notifier::Notifier<S>,
    telemetry: iceoryx2::port::publisher::Publisher<S, Telemetry, ()>,
    pub policy: Box<dyn Policy>,
    pub scorer: Box<dyn Scorer>,
    pub counters: LoopCounters,
    pub histograms: StageHistograms,
    pub settings: LoopSettings,
    names: ServiceNames,
    action_sequence: u64,
    sent: heapless::Deque<Credit, SENT_ACTIONS>,
    /// The action sent and not yet reported done.
    pending: Option<u64>,
    last_collided: bool,
    /// Collisions reported per answered action (ring keyed like `sent`).
    collided_actions: heapless::Deque<u64, SENT_ACTIONS>,
    last_frame_sequence: u64,
    last_timestamp_ns: u64,
    /// Loop-clock time of the last accepted frame (for the source timeout).
    last_frame_at_ns: Option<u64>,
    source_lost: bool,
    keyframe_index: u64,
    /// Episode of the last accepted frame (the scorer is reset when it changes).
    episode: Option<u64>,
    c_malloc: Option<alloc_probe::Counter>,
    lifecycle: Lifecycle,
    _node: Node<S>,
}

impl<S: Service> OnboardLoop<S> {
    pub fn new(
        names: &ServiceNames,
        policy: Box<dyn Policy>,
        scorer: Box<dyn Scorer>,
        settings: LoopSettings,
    ) -> Result<Self, LoopError> {
        let node = node::<S>()?;
        let frame_service = open_frame_service(&node, &names.frames)?;
        let frames = subscriber(&frame_service)?;
        let frame_event = open_frame_event(&node, &names.frame_event)?
            .listener_builder()
            .create()
            .map_err(port)?;
        let results = subscriber(&open_step_result_service(&node, &names.step_results)?)?;
        let actions = publisher(&open_action_service(&node, &names.actions)?)?;
        let keyframes = open_keyframe_service(&node, &names.keyframes)?
            .publisher_builder()
            .initial_max_slice_len(settings.keyframe_slot_bytes.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(port)?;
        let keyframe_event = open_keyframe_event(&node, &names.keyframe_event)?
            .notifier_builder()
            .create()
            .map_err(port)?;
        let telemetry = publisher(&open_telemetry_service(&node, &names.telemetry)?)?;
        let c_malloc = alloc_probe::c_heap_counter();
        Ok(OnboardLoop {
            frame_service,
            frames,
            frame_event,
            warned_unsignalled: false,
            results,
            actions,
            keyframes,
            keyframe_event,
            telemetry,
            policy,
            scorer,
            counters: LoopCounters {
                c_allocs: c_malloc.map(|_| [0; 4]),
                ..Default::default()
            },
            histograms: StageHistograms::new(),
            settings,
            names: names.clone(),
            action_sequence: 0,
            sent: heapless::Deque::new(),
            pending: None,
            last_collided: false,
            collided_actions: heapless::Deque::new(),
            last_frame_sequence: 0,
            last_timestamp_ns: 0,
            last_frame_at_ns: None,
            source_lost: false,
            keyframe_index: 0,
            episode: None,
            c_malloc,
            lifecycle: Lifecycle::New,
            _node: node,
        })
    }

    pub fn names(&self) -> &ServiceNames {
        &self.names
    }

    /// True when at least one publisher is attached to the camera service.
    pub fn source_present(&self) -> bool {
        self.frame_service.dynamic_config().number_of_publishers() > 0
    }

    /// Waits (outside the tick) for a camera source to attach. `timeout_ns = None` waits
    /// forever, logging every 5 s; otherwise a missing source is [`LoopError::SourceAbsent`].
    pub fn wait_for_source<C: Clock>(
        &self,
        clock: &mut C,
        timeout_ns: Option<u64>,
        stop: &std::sync::atomic::AtomicBool,
    ) -> Result<(), LoopError> {
        let start = clock.now_ns();
        let mut next_log = start + 5_000_000_000;
        while !self.source_present() {
            let now = clock.now_ns();
            if stop.load(std::sync::atomic::Ordering::Relaxed)
                || timeout_ns.is_some_and(|t| now - start >= t)
            {
                return Err(LoopError::SourceAbsent {
                    service: self.names.frames.clone(),
                    waited_s: (now - start) as f64 / 1e9,
                });
            }
            if now >= next_log {
                tracing::info!("waiting for a camera source on {:?}", self.names.frames);
                next_log += 5_000_000_000;
            }
            clock.sleep_until(now + 20_000_000);
        }
        Ok(())
    }

    pub fn lifecycle(&self) -> Lifecycle {
        self.lifecycle
    }

    /// Brings a real-time loop up: waits for a publisher on the camera service
    /// (`wait_ns: None` waits forever, logging every 5 s), ticks until the first frame
    /// arrives (the source may still be loading its scene), then resets the statistics so
    /// they hold the run alone. `stop` ends the wait early (Ctrl-C). Ticks are refused
    /// before a start.
    pub fn start<C: Clock>(
        &mut self,
        clock: &mut C,
        wait_ns: Option<u64>,
        stop: &std::sync::atomic::AtomicBool,
    ) -> Result<(), LoopError> {
        if self.lifecycle != Lifecycle::New {
            return Err(self.not_running());
        }
        self.wait_for_source(clock, wait_ns, stop)?;
        // the warm-up ticks run the loop; a failed start leaves it new, to be started again
        self.lifecycle = Lifecycle::Running;
        let warmed = self.warm_up(clock, wait_ns, stop);
        if warmed.is_err() {
            self.lifecycle = Lifecycle::New;
        }
        warmed
    }

    /// Ticks until the first frame arrives, then resets the statistics.
    fn warm_up<C: Clock>(
        &mut self,
        clock: &mut C,
        wait_ns: Option<u64>,
        stop: &std::sync::atomic::AtomicBool,
    ) -> Result<(), LoopError> {
        let start = clock.now_ns();
        while self.counters.frames == 0 {
            let now = clock.now_ns();
            if stop.load(std::sync::atomic::Ordering::Relaxed)
                || wait_ns.is_some_and(|t| now - start > t)
            {
                return Err(LoopError::SourceAbsent {
                    service: self.names.frames.clone(),
                    waited_s: (now - start) as f64 / 1e9,
                });
            }
            self.tick(clock, |_, _| {})?;
            clock.sleep_until(now + 20_000_000);
        }
        self.reset_stats();
        Ok(())
    }

    /// Brings a lock-step loop up: the driver steps the source itself and each episode's
    /// first frame is its first observation, so nothing is waited for or consumed here.
    pub fn start_lock_step(&mut self) -> Result<(), LoopError> {
        if self.lifecycle != Lifecycle::New {
            return Err(self.not_running());
        }
        self.lifecycle = Lifecycle::Running;
        Ok(())
    }

    /// Takes the loop down: publishes `stop` to the motion side (the robot halts instead of
    /// running out its last action's time-to-live) and refuses further ticks. Counters,
    /// histograms, the policy and the scorer stay readable for the report.
    pub fn stop<C: Clock>(&mut self, clock: &C) -> Result<(), LoopError> {
        if self.lifecycle == Lifecycle::Stopped {
            return Ok(());
        }
        self.lifecycle = Lifecycle::Stopped;
        self.publish_stop(clock)
    }

    fn not_running(&self) -> LoopError {
        LoopError::NotRunning {
            service: self.names.frames.clone(),
            state: self.lifecycle,
        }
    }

    /// Clears counters and histograms (after warm-up).
    pub fn reset_stats(&mut self) {
        self.counters = LoopCounters {
            c_allocs: self.c_malloc.map(|_| [0; 4]),
            ..Default::default()
        };
        self.histograms.clear();
    }

    /// Publishes `stop` (on shutdown, or when the camera source is gone).
    fn publish_stop<C: Clock>(&mut self, clock: &C) -> Result<(), LoopError> {
        self.action_sequence += 1;
        let mut a = Action::new(
            self.action_sequence,
            Primitive::Stop,
            self.last_frame_sequence,
            clock.now_ns(),
        );
        a.time_to_live_ns = 0;
        self.actions.send_copy(a).map_err(port)?;
        self.pending = None;
        Ok(())
    }

    /// Paces with `rate` and runs one tick: the tick starts when the camera signals a frame
    /// (or at the period's deadline without one; a late start is counted as a miss).
    pub fn run_tick<C: Clock>(
        &mut self,
        clock: &mut C,
        rate: &mut FixedRate,
        on_frame: impl FnMut(&FrameView, &Score),
    ) -> Result<TickOutcome, LoopError> {
        let wake = rate.wait_for_frame(clock, &mut Signalled(&self.frame_event));
        self.counters.deadline_misses = rate.misses;
        self.counters.worst_overrun_ns = rate.worst_overrun_ns;
        self.counters.frame_wakes = rate.frame_wakes;
        self.counters.timer_wakes = rate.timer_wakes;
        let mut out = self.tick(clock, on_frame)?;
        if wake == Wake::Frame {
            out.telemetry.flags |= telemetry_flags::FRAME_EVENT;
        }
        if !self.warned_unsignalled
            && rate.frame_wakes == 0
            && self.counters.frames >= UNSIGNALLED_FRAMES
        {
            self.warned_unsignalled = true;
            tracing::warn!(
                "the camera source on {:?} publishes frames but never signals {:?}: the loop paces by its period timer, so a frame waits up to a period for its action (update the source to notify after each frame)",
                self.names.frames,
                self.names.frame_event
            );
        }
        Ok(out)
    }

    fn c_heap(&self) -> u64 {
        self.c_malloc.map_or(0, |f| f())
    }

    fn add_c_allocs(&mut self, stage: Stage, since: u64) {
        let now = self.c_heap();
        if let Some(c) = self.counters.c_allocs.as_mut() {
            c[stage as usize] += now - since;
        }
    }

    fn remember(&mut self, credit: Credit) {
        if self.sent.is_full() {
            self.sent.pop_front();
        }
        let _ = self.sent.push_back(credit);
    }

    fn credit_for(&self, action_sequence: u64) -> Option<Credit> {
        self.sent
            .iter()
            .rev()
            .find(|c| c.action_sequence == action_sequence)
            .copied()
    }

    fn send_telemetry<C: Clock>(&mut self, clock: &C, mut t: Telemetry) -> Telemetry {
        t.clock_domain = clock.domain() as u32;
        t.tick = self.counters.ticks;
        t.deadline_misses = self.counters.deadline_misses;
        t.keyframes = self.counters.keyframes;
        t.rejected_frames = self.counters.rejected_frames;
        t.stale_ticks = self.counters.stale_ticks;
        // telemetry is best effort: nobody listening is fine, a failure is only counted
        let _ = self.telemetry.send_copy(t);
        t
    }

    fn on_stale<C: Clock>(&mut self, clock: &C, t0: u64, mut t: Telemetry) -> TickOutcome {
        self.counters.stale_ticks += 1;
        t.flags |= telemetry_flags::STALE;
        let now = clock.now_ns();
        if let Some(last) = self.last_frame_at_ns {
            if !self.source_lost && now.saturating_sub(last) > self.settings.source_timeout_ns {
                self.source_lost = true;
                self.counters.source_losses += 1;
                tracing::warn!(
                    "camera source on {:?} silent for {:.1} s: publishing stop",
                    self.names.frames,
                    (now - last) as f64 / 1e9
                );
                if self.publish_stop(clock).is_err() {
                    tracing::error!("could not publish stop");
                }
            }
        }
        if self.source_lost {
            t.flags |= telemetry_flags::SOURCE_LOST;
        }
        let tick_ns = clock.now_ns() - t0;
        self.histograms.record(Stage::Tick, tick_ns);
        t.stage_ns[Stage::Tick as usize] = tick_ns;
        t.timestamp_ns = t0;
        let t = self.send_telemetry(clock, t);
        TickOutcome {
            telemetry: t,
            ..TickOutcome::default()
        }
    }

    /// A tick whose queued frames were all refused.
    fn rejected_tick<C: Clock>(&mut self, clock: &C, t0: u64, mut t: Telemetry) -> TickOutcome {
        t.flags |= telemetry_flags::REJECTED;
        self.on_stale(clock, t0, t)
    }

    /// Whether a received frame may be used: it decodes, has the configured size and is not
    /// older than `floor` (the newest capture time accepted so far). A refused frame is
    /// counted by reason and logged, sparsely.
    fn admit(&mut self, header: &FrameHeader, payload: &[u8], floor: u64) -> bool {
        let n = self.counters.rejected_frames + 1;
        let seq = header.sequence;
        match FrameView::new(header, payload) {
            Err(e) => {
                self.counters.rejections.count(&e);
                if sparse(n) {
                    tracing::warn!("frame {seq} rejected: {e} ({n} rejected so far)");
                }
            }
            Ok(_)
                if self
                    .settings
                    .expect_size
                    .is_some_and(|size| size != (header.width, header.height)) =>
            {
                self.counters.rejections.size += 1;
                if sparse(n) {
                    let (w, h) = self.settings.expect_size.unwrap_or_default();
                    tracing::warn!(
                        "frame {seq} rejected: {}x{} but the loop is configured for {w}x{h} ({n} rejected so far)",
                        header.width,
                        header.height
                    );
                }
            }
            Ok(_) if header.capture_timestamp_ns < floor => {
                self.counters.rejections.backwards += 1;
                if sparse(n) {
                    tracing::warn!(
                        "frame {seq} rejected: timestamp went backwards ({} < {floor}) ({n} rejected so far)",
                        header.capture_timestamp_ns
                    );
                }
            }
            Ok(_) => return true,
        }
        self.counters.rejected_frames += 1;
        false
    }

    /// One tick. `on_frame` sees each accepted frame (bounded work only, e.g. counting).
    pub fn tick<C: Clock>(
        &mut self,
        clock: &C,
        mut on_frame: impl FnMut(&FrameView, &Score),
    ) -> Result<TickOutcome, LoopError> {
        if self.lifecycle != Lifecycle::Running {
            return Err(self.not_running());
        }
        let t0 = clock.now_ns();
        let m0 = self.c_heap();
        self.counters.ticks += 1;
        let mut out = TickOutcome::default();
        let mut t = Telemetry::default();
        // no primitive running when the tick began: the agent waited for this tick's frame
        let idle = self.pending.is_none();
        // when the running primitive ended, by the motion side's clock
        let mut ended_at_ns = None;

        // step results: is the running primitive done?
        while let Some(r) = self.results.receive().map_err(port)? {
            let r = *r.payload();
            let Ok(state) = r.decode() else {
                // another protocol version or an unknown state: not ours to act on
                self.counters.rejected_step_results += 1;
                continue;
            };
            if r.collided != 0
                && !self
                    .collided_actions
                    .iter()
                    .any(|&a| a == r.action_sequence)
            {
                if self.collided_actions.is_full() {
                    self.collided_actions.pop_front();
                }
                let _ = self.collided_actions.push_back(r.action_sequence);
            }
            if Some(r.action_sequence) == self.pending {
                self.last_collided |= r.collided != 0;
                // in progress: keep holding; anything else ends the primitive
                if state != MotionState::InProgress {
                    ended_at_ns = Some(r.timestamp_ns);
                    self.pending = None;
                    self.counters.collisions += (r.collided != 0) as u64;
                }
            }
        }

        // capture: every queued frame is checked, so a bad one is counted even when a good
        // one follows it; the newest good one is used, older good ones are skipped unread.
        // A source that was lost starts a new stream (maybe on a new clock): no floor.
        let rejected_before = self.counters.rejected_frames;
        let mut floor = if self.source_lost {
            0
        } else {
            self.last_timestamp_ns
        };
        let mut newest = None;
        while let Some(sample) = self.frames.receive().map_err(port)? {
            if self.admit(sample.user_header(), sample.payload(), floor) {
                floor = sample.user_header().capture_timestamp_ns;
                if newest.replace(sample).is_some() {
                    self.counters.skipped_frames += 1;
                }
            }
        }
        let t_capture = clock.now_ns();
        self.histograms.record(Stage::Capture, t_capture - t0);
        t.stage_ns[Stage::Capture as usize] = t_capture - t0;
        let rejected = self.counters.rejected_frames > rejected_before;
        let Some(sample) = newest else {
            self.add_c_allocs(Stage::Capture, m0);
            return Ok(if rejected {
                self.rejected_tick(clock, t0, t)
            } else {
                self.on_stale(clock, t0, t)
            });
        };
        let header = sample.user_header();
        // admitted above, so it decodes
        let Ok(frame) = FrameView::new(header, sample.payload()) else {
            self.add_c_allocs(Stage::Capture, m0);
            return Ok(self.on_stale(clock, t0, t));
        };
        if self.source_lost {
            // a new stream (a restarted source counts from 1 again, maybe on a new clock)
            tracing::info!("camera source on {:?} is back", self.names.frames);
            self.source_lost = false;
            self.last_timestamp_ns = 0;
            self.last_frame_sequence = 0;
        }
        if header.sequence == self.last_frame_sequence {
            self.add_c_allocs(Stage::Capture, m0);
            return Ok(self.on_stale(clock, t0, t));
        }
        self.last_timestamp_ns = header.capture_timestamp_ns;
        self.last_frame_sequence = header.sequence;
        self.last_frame_at_ns = Some(t_capture);
        self.counters.frames += 1;
        out.frame = Some(header.sequence);
        out.episode = header.episode_id;
        out.pose = Some(header.world_from_camera);
        out.credit = self.credit_for(header.answers_action);
        out.collided = self
            .collided_actions
            .iter()
            .any(|&a| a == header.answers_action);
        t.frame_sequence = header.sequence;
        t.rewarded_action = out.credit.map_or(0, |c| c.action_sequence);
        t.flags |= telemetry_flags::FRAME;
        self.add_c_allocs(Stage::Capture, m0);

        // a new episode voids the old one's running primitive (its answer may never come:
        // bridges drop the old episode's actions on a reset) and starts the scorer afresh
        let new_episode = self.episode != Some(header.episode_id);
        if new_episode {
            self.pending = None;
            self.last_collided = false;
        }

        // inference: only when the previous primitive is done (real-time), otherwise hold
        let t_inf = clock.now_ns();
        let m1 = self.c_heap();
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
            a.time_to_live_ns = self.settings.action_ttl_ns;
            self.actions.send_copy(a).map_err(port)?;
            self.pending = Some(self.action_sequence);
            self.remember(Credit {
                action_sequence: self.action_sequence,
                primitive,
            });
            self.counters.actions += 1;
            out.action = Some(primitive);
            out.action_sequence = self.action_sequence;
            t.action_sequence = self.action_sequence;
            t.primitive = primitive as u32;
            t.flags |= telemetry_flags::ACTION;
            let sent = clock.now_ns();
            // ready: the frame was captured once the primitive had ended, so the decision
            // waited for nothing but the frame
            let ready = idle || ended_at_ns.is_some_and(|t| t <= header.capture_timestamp_ns);
            self.counters.ready_decisions += ready as u64;
            if clock.domain() as u32 == header.clock_domain {
                let latency = sent.saturating_sub(header.capture_timestamp_ns);
                self.histograms.record(Stage::FrameToAction, latency);
                if ready {
                    self.histograms.record(Stage::FrameToActionReady, latency);
                }
            }
        } else {
            self.counters.held_ticks += 1;
        }
        let t_reward = clock.now_ns();
        self.histograms.record(Stage::Inference, t_reward - t_inf);
        t.stage_ns[Stage::Inference as usize] = t_reward - t_inf;
        self.add_c_allocs(Stage::Inference, m1);

        // reward / keyframe
        let m2 = self.c_heap();
        if new_episode {
            if self.episode.is_some() {
                self.scorer.reset();
            }
            self.episode = Some(header.episode_id);
        }
        match self.scorer.score(&frame) {
            Ok(score) => {
                on_frame(&frame, &score);
                out.score = Some(score);
                t.reward = score.reward;
                t.keypoints = score.keypoints as u32;
                t.inliers = score.inliers as u32;
            }
            Err(e) => {
                self.counters.scorer_errors += 1;
                if sparse(self.counters.scorer_errors) {
                    tracing::warn!(
                        "scorer: {e} ({} errors so far)",
                        self.counters.scorer_errors
                    );
                }
            }
        }
        let t_publish = clock.now_ns();
        self.histograms.record(Stage::Reward, t_publish - t_reward);
        t.stage_ns[Stage::Reward as usize] = t_publish - t_reward;
        self.add_c_allocs(Stage::Reward, m2);

        // publish: a keyframe copy for the mapper (woken by the event), then telemetry
        let m3 = self.c_heap();
        if let Some(score) = out.score.filter(|s| s.keyframe) {
            self.counters.keyframes += 1;
            t.flags |= telemetry_flags::KEYFRAME;
            match self.publish_keyframe(header, sample.payload(), &score) {
                Ok(index) => out.keyframe_index = Some(index),
                Err(e) => {
                    self.counters.keyframe_publish_failures += 1;
                    if sparse(self.counters.keyframe_publish_failures) {
                        tracing::warn!("keyframe not published: {e}");
                    }
                }
            }
        }
        drop(sample);
        let t_end = clock.now_ns();
        self.histograms.record(Stage::Publish, t_end - t_publish);
        t.stage_ns[Stage::Publish as usize] = t_end - t_publish;
        t.stage_ns[Stage::Tick as usize] = t_end - t0;
        t.timestamp_ns = t0;
        out.telemetry = self.send_telemetry(clock, t);
        self.add_c_allocs(Stage::Publish, m3);
        self.histograms.record(Stage::Tick, clock.now_ns() - t0);
        Ok(out)
    }

    fn publish_keyframe(
        &mut self,
        header: &FrameHeader,
        payload: &[u8],
        score: &Score,
    ) -> Result<u64, LoopError> {
        let mut sample = self
            .keyframes
            .loan_slice_uninit(payload.len())
            .map_err(port)?;
        self.keyframe_index += 1;
        *sample.user_header_mut() = KeyframeHeader {
            frame: *header,
            keyframe_index: self.keyframe_index,
            reward: score.reward,
            keypoints: score.keypoints as u32,
            inliers: score.inliers as u32,
            _reserved: 0,
        };
        let sample = sample.write_from_slice(payload);
        sample.send().map_err(port)?;
        self.keyframe_event.notify().map_err(port)?;
        Ok(self.keyframe_index)
    }
}
