//! The bridge server: publishes the simulator's frames over iceoryx2, straight into loaned
//! shared memory, and executes the actions it receives.
//!
//! Lock-step mode: one frame per action, the frame answers the action (training, evaluation).
//! Real-time mode: frames at a fixed camera rate while a primitive executes at configured
//! speeds; an action whose time-to-live expires stops the agent (deadman).
//!
//! Either way it answers control requests (`<prefix>/sim/control`): a new seeded episode,
//! or a view rendered at a given pose (published on `<prefix>/sim/views`), so evaluation and
//! training can drive a simulator in another process — this one, or the Python bridge.

use crate::node::{node, port, publisher, subscriber};
use crate::sim::Simulator;
use crate::wire::*;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use thiserror::Error;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mode {
    LockStep,
    RealTime {
        camera_hz: f32,
        /// Forward speed, metres per second.
        linear_mps: f32,
        /// Turn speed, degrees per second.
        angular_dps: f32,
    },
}

impl Mode {
    pub fn real_time_default() -> Self {
        Mode::RealTime {
            camera_hz: 10.0,
            linear_mps: 0.5,
            angular_dps: 45.0,
        }
    }
}

#[derive(Debug, Clone)]
pub struct BridgeConfig {
    pub names: ServiceNames,
    pub mode: Mode,
    pub with_depth: bool,
}

impl BridgeConfig {
    /// Lock-step with depth: what the training, evaluation and test drivers serve.
    pub fn lock_step(names: ServiceNames) -> Self {
        BridgeConfig {
            names,
            mode: Mode::LockStep,
            with_depth: true,
        }
    }
}

/// Counters a test or an operator reads.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeStats {
    pub frames: u64,
    pub actions: u64,
    /// Actions refused: unknown primitive, wrong protocol version, or decided on a frame this
    /// source never published.
    pub rejected: u64,
    pub collisions: u64,
    pub expired: u64,
    /// Control requests done, and refused (bad version, kind or pose).
    pub control: u64,
    pub control_refused: u64,
}

#[derive(Debug, Error)]
pub enum BridgeError {
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error(transparent)]
    Port(#[from] crate::node::PortError),
    #[error(transparent)]
    Render(#[from] crate::sim::render::RenderError),
}

/// A publisher of whole frames (the frame service's types), slices preallocated.
fn frame_publisher<S: Service>(
    node: &Node<S>,
    name: &str,
    frame_len: usize,
) -> Result<iceoryx2::port::publisher::Publisher<S, [u8], FrameHeader>, BridgeError> {
    Ok(open_frame_service(node, name)?
        .publisher_builder()
        .initial_max_slice_len(frame_len)
        .allocation_strategy(AllocationStrategy::Static)
        .create()
        .map_err(port)?)
}

/// The two frame streams a bridge publishes.
#[derive(Clone, Copy)]
enum Stream {
    /// The agent's camera (`<prefix>/camera/frames`).
    Frames,
    /// Views at requested poses (`<prefix>/sim/views`).
    Views,
}

struct Running {
    action: Action,
    primitive: Primitive,
    progress: f32,
    collided: bool,
}

pub struct BridgeServer<S: Service> {
    pub sim: Simulator,
    config: BridgeConfig,
    frames: iceoryx2::port::publisher::Publisher<S, [u8], FrameHeader>,
    /// Raised after each camera frame (the loop's tick waits on it).
    frame_event: iceoryx2::port::notifier::Notifier<S>,
    actions: iceoryx2::port::subscriber::Subscriber<S, Action, ()>,
    results: iceoryx2::port::publisher::Publisher<S, StepResult, ()>,
    control: iceoryx2::port::subscriber::Subscriber<S, ControlRequest, ()>,
    replies: iceoryx2::port::publisher::Publisher<S, ControlReply, ()>,
    views: iceoryx2::port::publisher::Publisher<S, [u8], FrameHeader>,
    view_sequence: u64,
    /// The last control reply: a repeated request (the driver re-sends until answered)
    /// gets it again instead of a second reset or render.
    last_reply: Option<ControlReply>,
    depth_scratch: Vec<f32>,
    frame_len: usize,
    depth_offset: u32,
    sequence: u64,
    episode_id: u64,
    last_answered: u64,
    /// The publisher of the last action taken: a new one is a new driver.
    driver: Option<iceoryx2::identifiers::UniquePublisherId>,
    /// The last action that ran to completion (real-time), answered by later frames.
    last_done: u64,
    running: Option<Running>,
    pub stats: BridgeStats,
    // kept last so the ports above drop before the node
    _node: Node<S>,
}

impl<S: Service> BridgeServer<S> {
    pub fn new(sim: Simulator, config: BridgeConfig) -> Result<Self, BridgeError> {
        let node = node::<S>()?;
        let (w, h) = (sim.config.width, sim.config.height);
        let (frame_len, depth_offset) = frame_layout(w, h, config.with_depth);
        let frames = frame_publisher(&node, &config.names.frames, frame_len)?;
        let frame_event = open_frame_event(&node, &config.names.frame_event)?
            .notifier_builder()
            .create()
            .map_err(port)?;
        let actions = subscriber(&open_action_service(&node, &config.names.actions)?)?;
        let results = publisher(&open_step_result_service(
            &node,
            &config.names.step_results,
        )?)?;
        let control = subscriber(&open_control_service(&node, &config.names.control)?)?;
        let replies = publisher(&open_control_reply_service(
            &node,
            &config.names.control_replies,
        )?)?;
        let views = frame_publisher(&node, &config.names.views, frame_len)?;
        Ok(BridgeServer {
            depth_scratch: vec![0.0; (w * h) as usize],
            sim,
            config,
            frames,
            frame_event,
            actions,
            results,
            control,
            replies,
            views,
            view_sequence: 0,
            last_reply: None,
            frame_len,
            depth_offset,
            sequence: 0,
            episode_id: 1,
            last_answered: 0,
            driver: None,
            last_done: 0,
            running: None,
            stats: BridgeStats::default(),
            _node: node,
        })
    }

    /// The simulator back (its services close).
    pub fn into_sim(self) -> Simulator {
        self.sim
    }

    pub fn frame_sequence(&self) -> u64 {
        self.sequence
    }

    pub fn episode_id(&self) -> u64 {
        self.episode_id
    }

    /// Starts a new episode (lock-step training and evaluation): optionally another
    /// simulator (scene), a seeded start pose, the next episode id, and a first frame that
    /// answers no action. Actions still queued belong to the old episode and are dropped.
    /// Returns the simulator replaced, if any.
    pub fn new_episode(
        &mut self,
        sim: Option<Simulator>,
        seed: u64,
        now_ns: u64,
    ) -> Result<Option<Simulator>, BridgeError> {
        let old = match sim {
            Some(s) => {
                assert_eq!(
                    (s.config.width, s.config.height),
                    (self.sim.config.width, self.sim.config.height),
                    "a replacement simulator renders the frame size the services were sized for"
                );
                Some(std::mem::replace(&mut self.sim, s))
            }
            None => None,
        };
        // actions still queued belong to the old episode; the new one may come from another
        // driver whose action sequence starts again at 1
        while self.actions.receive().map_err(port)?.is_some() {}
        self.last_answered = 0;
        self.running = None;
        self.sim.reset(seed);
        self.episode_id += 1;
        self.publish_frame(0, self.clock_domain(), now_ns)?;
        Ok(old)
    }

    /// The clock the mode's frames are stamped with: virtual in lock-step, monotonic live.
    fn clock_domain(&self) -> ClockDomain {
        match self.config.mode {
            Mode::LockStep => ClockDomain::Virtual,
            Mode::RealTime { .. } => ClockDomain::Monotonic,
        }
    }

    /// Renders the current view into a loaned sample and publishes it.
    pub fn publish_frame(
        &mut self,
        answers_action: u64,
        clock: ClockDomain,
        now_ns: u64,
    ) -> Result<u64, BridgeError> {
        let pose = self.sim.pose();
        self.sequence += 1;
        let header = self.header(self.sequence, answers_action, clock, now_ns, pose);
        self.send_rendered(Stream::Frames, header)?;
        self.frame_event.notify().map_err(port)?;
        self.stats.frames += 1;
        Ok(self.sequence)
    }

    /// The view at `pose` (the agent stays where it is) on the view service; its sequence.
    pub fn publish_view(&mut self, pose: Pose, now_ns: u64) -> Result<u64, BridgeError> {
        self.view_sequence += 1;
        let header = self.header(self.view_sequence, 0, self.clock_domain(), now_ns, pose);
        self.send_rendered(Stream::Views, header)?;
        Ok(self.view_sequence)
    }

    /// Renders the view at `header.world_from_camera` (colour, and depth when configured)
    /// straight into a loaned sample of `stream` and sends it with `header`.
    ///
    /// A live camera frame is stamped when its image is complete: the simulated world does
    /// not move while it renders, so the frame shows the world as it is at publication, and
    /// `frame_to_action` measures the loop, not the renderer (`vantage bench sim` times that).
    fn send_rendered(
        &mut self,
        stream: Stream,
        mut header: FrameHeader,
    ) -> Result<(), BridgeError> {
        let publisher = match stream {
            Stream::Frames => &self.frames,
            Stream::Views => &self.views,
        };
        let mut sample = publisher.loan_slice(self.frame_len).map_err(port)?;
        let payload = sample.payload_mut();
        let colour_len = (header.width * header.height * 3) as usize;
        self.sim.render_at_into(
            &header.world_from_camera,
            &mut payload[..colour_len],
            &mut self.depth_scratch,
        )?;
        if self.config.with_depth {
            write_depth_mm(
                &self.depth_scratch,
                &mut payload[self.depth_offset as usize..],
            );
        }
        if matches!(stream, Stream::Frames) && header.clock_domain == ClockDomain::Monotonic as u32
        {
            header.capture_timestamp_ns = monotonic_ns();
        }
        *sample.user_header_mut() = header;
        sample.send().map_err(port)?;
        Ok(())
    }

    fn header(
        &self,
        sequence: u64,
        answers_action: u64,
        clock: ClockDomain,
        now_ns: u64,
        pose: Pose,
    ) -> FrameHeader {
        let (w, h) = (self.sim.config.width, self.sim.config.height);
        FrameHeader {
            protocol_version: PROTOCOL_VERSION,
            clock_domain: clock as u32,
            sequence,
            capture_timestamp_ns: now_ns,
            answers_action,
            episode_id: self.episode_id,
            world_from_camera: pose,
            pose_quality: PoseQuality::GroundTruth as u32,
            intrinsics: self.sim.config.intrinsics(),
            width: w,
            height: h,
            pixel_format: PixelFormat::Rgb8 as u32,
            depth_format: if self.config.with_depth {
                DepthFormat::U16Millimetres as u32
            } else {
                DepthFormat::None as u32
            },
            depth_offset: self.depth_offset,
        }
    }

    /// Answers every pending control request; returns how many were done (refusals — a
    /// bad version, kind or pose — are answered and counted, never fatal).
    pub fn serve_control(&mut self, now_ns: u64) -> Result<usize, BridgeError> {
        let mut done = 0;
        while let Some(sample) = self.control.receive().map_err(port)? {
            let request = *sample.payload();
            drop(sample);
            if let Some(last) = self
                .last_reply
                .filter(|r| r.request_id == request.request_id)
            {
                self.replies.send_copy(last).map_err(port)?;
                continue;
            }
            let reply = match request.decode() {
                Ok(ControlKind::NewEpisode) => {
                    self.new_episode(None, request.seed, now_ns)?;
                    ControlReply::done(request.request_id, self.episode_id, self.sequence)
                }
                Ok(ControlKind::RenderAtPose) => {
                    let view = self.publish_view(request.world_from_camera, now_ns)?;
                    ControlReply::done(request.request_id, self.episode_id, view)
                }
                Ok(ControlKind::RenderAtNavigablePose) => {
                    let pose = self.sim.navigable_pose(request.seed);
                    let view = self.publish_view(pose, now_ns)?;
                    ControlReply::done(request.request_id, self.episode_id, view)
                }
                Err(e) => {
                    tracing::warn!("refused control request {}: {e}", request.request_id);
                    self.stats.control_refused += 1;
                    ControlReply::refused(request.request_id, self.episode_id, &e.to_string())
                }
            };
            self.replies.send_copy(reply).map_err(port)?;
            self.last_reply = Some(reply);
            if reply.status == ControlStatus::Done as u32 {
                self.stats.control += 1;
                done += 1;
            }
        }
        Ok(done)
    }

    fn publish_result(
        &mut self,
        action: &Action,
        state: MotionState,
        collided: bool,
        now_ns: u64,
    ) -> Result<(), BridgeError> {
        self.publish_result_for(action, state, collided, self.sequence, now_ns)
    }

    /// A step result naming `frame_sequence` as the frame that shows it.
    fn publish_result_for(
        &mut self,
        action: &Action,
        state: MotionState,
        collided: bool,
        frame_sequence: u64,
        now_ns: u64,
    ) -> Result<(), BridgeError> {
        let mut r = StepResult::new(action.sequence, frame_sequence, self.episode_id);
        r.motion_state = state as u32;
        r.collided = collided as u8;
        r.timestamp_ns = now_ns;
        self.results.send_copy(r).map_err(port)?;
        Ok(())
    }

    /// Validates an action; a bad one is counted and answered with `Rejected`. Sequences
    /// are per driver: actions from another publisher than the last one (a restarted
    /// loop, which counts from 1 again) start afresh instead of being refused as stale.
    fn accept(
        &mut self,
        action: &Action,
        origin: iceoryx2::identifiers::UniquePublisherId,
        now_ns: u64,
    ) -> Result<Option<Primitive>, BridgeError> {
        if self.driver != Some(origin) {
            if self.driver.is_some() {
                tracing::info!(
                    "actions from a new driver (a restarted loop?): its sequence starts afresh"
                );
            }
            self.driver = Some(origin);
            self.last_answered = 0;
        }
        let verdict = match action.decode() {
            Ok(_) if action.decided_on_frame > self.sequence => Err(format!(
                "decided on frame {} which this source never published (newest {})",
                action.decided_on_frame, self.sequence
            )),
            Ok(_) if action.sequence <= self.last_answered => Err(format!(
                "stale action {} (already at {})",
                action.sequence, self.last_answered
            )),
            Ok(p) => Ok(p),
            Err(e) => Err(e.to_string()),
        };
        match verdict {
            Ok(p) => {
                self.stats.actions += 1;
                self.last_answered = action.sequence;
                Ok(Some(p))
            }
            Err(reason) => {
                tracing::warn!("rejected action {}: {reason}", action.sequence);
                self.stats.rejected += 1;
                self.publish_result(action, MotionState::Rejected, false, now_ns)?;
                Ok(None)
            }
        }
    }

    /// Lock-step: executes every pending action whole and answers each with one frame.
    /// Returns how many actions were executed.
    pub fn step_lock_step(&mut self, now_ns: u64) -> Result<usize, BridgeError> {
        let mut executed = 0;
        while let Some(sample) = self.actions.receive().map_err(port)? {
            let (action, origin) = (*sample.payload(), sample.origin());
            drop(sample);
            let Some(primitive) = self.accept(&action, origin, now_ns)? else {
                continue;
            };
            let motion = self.sim.step(primitive);
            self.stats.collisions += motion.collided as u64;
            // the result first: a loop in another process that sees the frame has the
            // result too, so it never holds on a frame that already answers its action
            let next_frame = self.sequence + 1;
            self.publish_result_for(
                &action,
                MotionState::Done,
                motion.collided,
                next_frame,
                now_ns,
            )?;
            self.publish_frame(action.sequence, ClockDomain::Virtual, now_ns)?;
            executed += 1;
        }
        Ok(executed)
    }

    /// Real-time: advances the running primitive by `dt`, takes new actions (a newer action
    /// pre-empts the running one), enforces time-to-live, and publishes one frame.
    pub fn step_real_time(&mut self, dt_s: f32, now_ns: u64) -> Result<(), BridgeError> {
        let Mode::RealTime {
            linear_mps,
            angular_dps,
            ..
        } = self.config.mode
        else {
            return self.step_lock_step(now_ns).map(|_| ());
        };
        while let Some(sample) = self.actions.receive().map_err(port)? {
            let (action, origin) = (*sample.payload(), sample.origin());
            drop(sample);
            if let Some(primitive) = self.accept(&action, origin, now_ns)? {
                if let Some(prev) = self.running.take() {
                    self.publish_result(&prev.action, MotionState::Done, prev.collided, now_ns)?;
                }
                self.running = Some(Running {
                    action,
                    primitive,
                    progress: 0.0,
                    collided: false,
                });
            }
        }
        if let Some(mut run) = self.running.take() {
            let ttl = run.action.time_to_live_ns;
            if ttl > 0 && now_ns > run.action.timestamp_ns.saturating_add(ttl) {
                self.stats.expired += 1;
                tracing::warn!(
                    "action {} expired after {} ms; stopping",
                    run.action.sequence,
                    ttl / 1_000_000
                );
                self.publish_result(&run.action, MotionState::Expired, run.collided, now_ns)?;
            } else {
                let cfg = self.sim.config.agent;
                let rate = match run.primitive {
                    Primitive::MoveForward => linear_mps / cfg.forward_step_m,
                    Primitive::TurnLeft | Primitive::TurnRight => {
                        angular_dps.to_radians() / cfg.turn_step_rad
                    }
                    Primitive::Stop => f32::INFINITY,
                };
                let slice = (rate * dt_s).min(1.0 - run.progress);
                let motion = self.sim.step_partial(run.primitive, slice);
                run.progress += slice;
                if motion.collided && !run.collided {
                    self.stats.collisions += 1;
                }
                run.collided |= motion.collided;
                if run.progress >= 1.0 - 1e-6 {
                    self.publish_result(&run.action, MotionState::Done, run.collided, now_ns)?;
                    self.last_done = run.action.sequence;
                } else {
                    self.publish_result(
                        &run.action,
                        MotionState::InProgress,
                        run.collided,
                        now_ns,
                    )?;
                    self.running = Some(run);
                }
            }
        }
        let answers = self
            .running
            .as_ref()
            .map(|r| r.action.sequence)
            .unwrap_or(self.last_done);
        self.publish_frame(answers, ClockDomain::Monotonic, now_ns)?;
        Ok(())
    }

    /// Serves until `stop` is set: lock-step polls for actions (publishing a first frame so the
    /// consumer has something to decide on); real-time runs at the camera rate with absolute
    /// deadlines.
    pub fn serve(&mut self, stop: &AtomicBool) -> Result<(), BridgeError> {
        match self.config.mode {
            Mode::LockStep => {
                let mut now = 0u64;
                self.publish_frame(0, ClockDomain::Virtual, now)?;
                let mut idle = 0u32;
                while !stop.load(Ordering::Relaxed) {
                    if self.step_lock_step(now)? + self.serve_control(now)? > 0 {
                        now += 100_000_000;
                        idle = 0;
                    } else {
                        idle += 1;
                        // deliver the newest frame (history) to subscribers that joined late
                        if idle.is_multiple_of(50) {
                            self.frames.update_connections().map_err(port)?;
                        }
                        std::thread::sleep(Duration::from_micros(200));
                    }
                }
            }
            Mode::RealTime { camera_hz, .. } => {
                let period = (1e9 / camera_hz as f64) as u64;
                let mut next = monotonic_ns();
                while !stop.load(Ordering::Relaxed) {
                    self.serve_control(monotonic_ns())?;
                    self.step_real_time(1.0 / camera_hz, monotonic_ns())?;
                    next += period;
                    let now = monotonic_ns();
                    if next > now {
                        std::thread::sleep(Duration::from_nanos(next - now));
                    } else {
                        next = now; // late: resynchronise, never burst
                    }
                }
            }
        }
        Ok(())
    }
}
