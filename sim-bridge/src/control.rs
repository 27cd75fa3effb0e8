//! The driver's side of the control service: ask a simulator bridge in another process —
//! [`crate::server::BridgeServer`] (`vantage sim`) or the Python bridge (Habitat-Sim) — for a
//! new seeded episode or for the view at a pose, and wait for the answer.
//!
//! Not for the loop's critical path: calls block (polling, with a timeout) and allocate the
//! view they return. A request is re-sent every [`RESEND`] until answered, because a bridge
//! that is still starting has no subscriber yet and iceoryx2 keeps no history on control
//! services; bridges answer a repeated request id without acting twice.

use crate::node::{node, port, publisher, subscriber};
use crate::wire::*;
use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use std::time::{Duration, Instant};
use thiserror::Error;

/// Draws of a navigable pose per held-out view before the farthest is taken.
pub const HELD_OUT_TRIES: u64 = 8;

/// How often an unanswered request is sent again.
pub const RESEND: Duration = Duration::from_millis(100);

#[derive(Debug, Error)]
pub enum ControlError {
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error(transparent)]
    Port(#[from] crate::node::PortError),
    #[error(
        "no answer to {what} on {service:?} within {waited_ms} ms: is a bridge serving this \
         prefix (`vantage sim --prefix …` or `python -m vantage_bridge --prefix …`), and does \
         it speak wire protocol {PROTOCOL_VERSION}?"
    )]
    Timeout {
        what: &'static str,
        service: String,
        waited_ms: u64,
    },
    #[error("the bridge refused {what}: {reason}")]
    Refused { what: &'static str, reason: String },
    #[error("the bridge's view {sequence} is malformed: {error}")]
    BadView { sequence: u64, error: WireError },
}

/// A new episode, as the bridge reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeStarted {
    pub episode_id: u64,
    /// Sequence of the episode's first frame on the frame service.
    pub first_frame: u64,
}

/// A view rendered at a requested pose.
#[derive(Debug, Clone)]
pub struct View {
    pub header: FrameHeader,
    pub rgb: Vec<u8>,
    /// Metres, 0 = none; `None` when the bridge sends no depth.
    pub depth_m: Option<Vec<f32>>,
}

pub struct SimControl<S: Service> {
    names: ServiceNames,
    requests: iceoryx2::port::publisher::Publisher<S, ControlRequest, ()>,
    replies: iceoryx2::port::subscriber::Subscriber<S, ControlReply, ()>,
    views: iceoryx2::port::subscriber::Subscriber<S, [u8], FrameHeader>,
    next_id: u64,
    // kept last so the ports above drop before the node
    _node: Node<S>,
}

impl<S: Service> SimControl<S> {
    pub fn new(names: &ServiceNames) -> Result<Self, ControlError> {
        let node = node::<S>()?;
        let requests = publisher(&open_control_service(&node, &names.control)?)?;
        let replies = subscriber(&open_control_reply_service(&node, &names.control_replies)?)?;
        let views = subscriber(&open_frame_service(&node, &names.views)?)?;
        Ok(SimControl {
            names: names.clone(),
            requests,
            replies,
            views,
            // unique across drivers (a bridge re-answers a repeated id without acting twice)
            next_id: monotonic_ns().max(1),
            _node: node,
        })
    }

    /// Sends `request` (again every [`RESEND`]) until the reply naming it arrives.
    fn call(
        &mut self,
        request: ControlRequest,
        what: &'static str,
        timeout: Duration,
    ) -> Result<ControlReply, ControlError> {
        let mut sent: Option<Instant> = None;
        let service = self.names.control.clone();
        poll_until(what, service, Instant::now() + timeout, || {
            if sent.is_none_or(|t| t.elapsed() >= RESEND) {
                self.requests.send_copy(request).map_err(port)?;
                sent = Some(Instant::now());
            }
            while let Some(sample) = self.replies.receive().map_err(port)? {
                let reply = *sample.payload();
                if reply.request_id != request.request_id {
                    continue; // an answer to an earlier, repeated request
                }
                if reply.protocol_version != PROTOCOL_VERSION {
                    return Err(ControlError::Refused {
                        what,
                        reason: WireError::Version {
                            got: reply.protocol_version,
                        }
                        .to_string(),
                    });
                }
                if reply.status != ControlStatus::Done as u32 {
                    return Err(ControlError::Refused {
                        what,
                        reason: reply.reason(),
                    });
                }
                return Ok(Some(reply));
            }
            Ok(None)
        })
    }

    fn next_request_id(&mut self) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        id
    }

    /// Resets the bridge to the seeded start of a new episode.
    pub fn new_episode(
        &mut self,
        seed: u64,
        timeout: Duration,
    ) -> Result<EpisodeStarted, ControlError> {
        let id = self.next_request_id();
        let reply = self.call(
            ControlRequest::new_episode(id, seed),
            "a new episode",
            timeout,
        )?;
        Ok(EpisodeStarted {
            episode_id: reply.episode_id,
            first_frame: reply.frame_sequence,
        })
    }

    /// The view at `pose` (a `world_from_camera`); the agent does not move.
    pub fn render_at(&mut self, pose: Pose, timeout: Duration) -> Result<View, ControlError> {
        self.view(
            |id| ControlRequest::render_at(id, pose),
            "a view at a pose",
            timeout,
        )
    }

    /// The view at a pose drawn with `seed` where the agent could stand (the pose is the
    /// view's `world_from_camera`); the agent does not move.
    pub fn render_at_navigable(
        &mut self,
        seed: u64,
        timeout: Duration,
    ) -> Result<View, ControlError> {
        self.view(
            |id| ControlRequest::render_at_navigable(id, seed),
            "a view at a navigable pose",
            timeout,
        )
    }

    /// `count` held-out views at navigable poses drawn from `seed`, each at least
    /// `min_distance_m` from `away_from` in the floor plane — or, where the free space is
    /// too small for that, the farthest of [`HELD_OUT_TRIES`] draws.
    pub fn held_out_views(
        &mut self,
        count: usize,
        seed: u64,
        away_from: &Pose,
        min_distance_m: f32,
        timeout: Duration,
    ) -> Result<Vec<View>, ControlError> {
        let floor_xz = |p: &Pose| glam::Vec2::new(p.translation_m[0], p.translation_m[2]);
        let origin = floor_xz(away_from);
        let mut views = Vec::with_capacity(count);
        for i in 0..count as u64 {
            let mut best: Option<(f32, View)> = None;
            for t in 0..HELD_OUT_TRIES {
                let draw = seed ^ (i * HELD_OUT_TRIES + t + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
                let view = self.render_at_navigable(draw, timeout)?;
                let d = floor_xz(&view.header.world_from_camera).distance(origin);
                if best.as_ref().is_none_or(|(b, _)| d > *b) {
                    best = Some((d, view));
                }
                if d >= min_distance_m {
                    break;
                }
            }
            views.push(best.expect("at least one draw").1);
        }
        Ok(views)
    }

    /// Sends a request for a view (made with its id) and waits for the reply and then the
    /// view it names.
    fn view(
        &mut self,
        request: impl FnOnce(u64) -> ControlRequest,
        what: &'static str,
        timeout: Duration,
    ) -> Result<View, ControlError> {
        let deadline = Instant::now() + timeout;
        let request = request(self.next_request_id());
        let reply = self.call(request, what, timeout)?;
        let service = self.names.views.clone();
        poll_until("the view itself", service, deadline, || {
            while let Some(sample) = self.views.receive().map_err(port)? {
                if sample.user_header().sequence != reply.frame_sequence {
                    continue; // an older view (or one rendered for a repeated request)
                }
                let view =
                    FrameView::new(sample.user_header(), sample.payload()).map_err(|error| {
                        ControlError::BadView {
                            sequence: reply.frame_sequence,
                            error,
                        }
                    })?;
                return Ok(Some(View {
                    header: *sample.user_header(),
                    rgb: view.rgb.to_vec(),
                    depth_m: view
                        .depth_mm
                        .map(|d| d.iter().map(|&mm| mm as f32 / 1000.0).collect()),
                }));
            }
            Ok(None)
        })
    }
}

/// Calls `attempt` every 0.5 ms until it yields a value, fails, or `deadline` passes (a
/// timeout naming `what` and `service`).
fn poll_until<T>(
    what: &'static str,
    service: String,
    deadline: Instant,
    mut attempt: impl FnMut() -> Result<Option<T>, ControlError>,
) -> Result<T, ControlError> {
    let start = Instant::now();
    loop {
        if let Some(value) = attempt()? {
            return Ok(value);
        }
        if Instant::now() > deadline {
            return Err(ControlError::Timeout {
                what,
                service,
                waited_ms: start.elapsed().as_millis() as u64,
            });
        }
        std::thread::sleep(Duration::from_micros(500));
    }
}
