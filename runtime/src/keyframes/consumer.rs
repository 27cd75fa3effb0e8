//! The mapper side of the keyframe service: a consumer in its own thread (or process), woken
//! by the loop's keyframe event, handing each keyframe to a [`KeyframeSink`] — the 3DGS
//! mapper, or the demo's report writer. Work here may take any time: the loop never waits
//! for it, and when it falls behind the service drops its oldest unread keyframes, which
//! the consumer counts from gaps in `keyframe_index`.

use crate::onboard::LoopError;
use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use vantage_sim_bridge::node::{node, port};
use vantage_sim_bridge::wire::*;

/// What consumes keyframes. Runs beside the loop, so it may block, allocate and take time.
pub trait KeyframeSink: Send + 'static {
    fn name(&self) -> &'static str;
    fn insert(&mut self, header: &KeyframeHeader, frame: &FrameView);
    /// For the owner to get its concrete sink back after the run.
    fn as_any(&self) -> &dyn std::any::Any;
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any;
    /// Called when no keyframe arrived for a while: a mapper optimises here (the continuous
    /// schedule). Keep each call short (tens of milliseconds) so stopping stays prompt.
    fn idle(&mut self) {}
    /// The 3DGS map this sink builds, if any, and the factor its keyframes are downsampled
    /// by (a viewer beside the mapper logs and renders it).
    fn mapper(&mut self) -> Option<(&mut vantage_recon::mapper::Mapper, u32)> {
        None
    }
}

/// Counts keyframes and keeps their poses (the simplest sink; tests and `vantage run`).
#[derive(Debug, Default)]
pub struct PoseLog {
    pub poses: Vec<(u64, Pose)>,
}

impl KeyframeSink for PoseLog {
    fn name(&self) -> &'static str {
        "pose_log"
    }
    fn insert(&mut self, header: &KeyframeHeader, _frame: &FrameView) {
        self.poses
            .push((header.keyframe_index, header.frame.world_from_camera));
    }
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

/// What a [`Wrapped`] sink adds to the sink it wraps.
pub trait SinkHook: Send + 'static {
    /// Before the wrapped sink takes a keyframe.
    fn before_insert(&mut self, _header: &KeyframeHeader, _frame: &FrameView) {}
    /// After the wrapped sink's [`KeyframeSink::idle`].
    fn after_idle(&mut self, _inner: &mut dyn KeyframeSink) {}
}

/// A sink wrapped with a [`SinkHook`] (a fault to inject, a recording to log into). To its
/// owner it is the wrapped sink: the same name, mapper and `as_any`, so the owner gets that
/// sink back as if it had not been wrapped.
pub struct Wrapped<H> {
    pub inner: Box<dyn KeyframeSink>,
    pub hook: H,
}

impl<H: SinkHook> Wrapped<H> {
    pub fn boxed(inner: Box<dyn KeyframeSink>, hook: H) -> Box<dyn KeyframeSink> {
        Box::new(Wrapped { inner, hook })
    }
}

impl<H: SinkHook> KeyframeSink for Wrapped<H> {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn insert(&mut self, header: &KeyframeHeader, frame: &FrameView) {
        self.hook.before_insert(header, frame);
        self.inner.insert(header, frame);
    }
    fn idle(&mut self) {
        self.inner.idle();
        self.hook.after_idle(&mut *self.inner);
    }
    fn mapper(&mut self) -> Option<(&mut vantage_recon::mapper::Mapper, u32)> {
        self.inner.mapper()
    }
    fn as_any(&self) -> &dyn std::any::Any {
        self.inner.as_any()
    }
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self.inner.as_any_mut()
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ConsumerStats {
    pub received: u64,
    /// Keyframes lost to overflow (gaps in `keyframe_index`).
    pub dropped: u64,
    /// Keyframes refused: a header or payload that did not validate, or an absurd pose.
    pub rejected: u64,
    pub last_index: u64,
}

/// A keyframe whose camera is further than this from the world origin is refused: no room,
/// building or field a robot maps is this large, and a pose this far is a broken source.
pub const MAX_KEYFRAME_DISTANCE_M: f32 = 1.0e4;

/// Why a consumer refused a keyframe.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refused {
    #[error(transparent)]
    Frame(#[from] WireError),
    #[error("it has no pose (pose_quality Invalid): a map cannot place it; publish keyframes only for frames with a pose")]
    NoPose,
    #[error("its camera is {distance_m:.3e} m from the origin (more than {MAX_KEYFRAME_DISTANCE_M} m); the pose source is broken")]
    TooFar { distance_m: f64 },
}

/// What a keyframe must pass before it reaches a sink: its frame decodes ([`FrameView::new`]),
/// it has a pose, and its camera lies within [`MAX_KEYFRAME_DISTANCE_M`] of the origin (which
/// would otherwise seed the map where no view can reach).
pub fn check<'a>(header: &'a KeyframeHeader, payload: &'a [u8]) -> Result<FrameView<'a>, Refused> {
    let frame = FrameView::new(&header.frame, payload)?;
    if frame.pose_quality() == PoseQuality::Invalid {
        return Err(Refused::NoPose);
    }
    let t = glam::Vec3::from_array(header.frame.world_from_camera.translation_m);
    let distance_m = t.as_dvec3().length();
    // decoded poses are finite; a NaN would be refused all the same
    if distance_m.is_nan() || distance_m > MAX_KEYFRAME_DISTANCE_M as f64 {
        return Err(Refused::TooFar { distance_m });
    }
    Ok(frame)
}

/// Publishers whose streams a consumer tells apart (the service allows 2).
const MAX_STREAMS: usize = 4;

pub struct KeyframeConsumer<S: Service> {
    keyframes: iceoryx2::port::subscriber::Subscriber<S, [u8], KeyframeHeader>,
    /// Each publisher's last keyframe index (its stream's gaps are dropped keyframes).
    streams: Vec<(iceoryx2::identifiers::UniquePublisherId, u64)>,
    listener: iceoryx2::port::listener::Listener<S>,
    pub stats: ConsumerStats,
    _node: Node<S>,
}

impl<S: Service> KeyframeConsumer<S> {
    /// Subscribes with a queue of `buffer` keyframes (at most [`KEYFRAME_BUFFER_MAX`]).
    pub fn new(names: &ServiceNames, buffer: usize) -> Result<Self, LoopError> {
        let node = node::<S>()?;
        let keyframes = open_keyframe_service(&node, &names.keyframes)?
            .subscriber_builder()
            .buffer_size(buffer.clamp(1, KEYFRAME_BUFFER_MAX))
            .create()
            .map_err(port)?;
        let listener = open_keyframe_event(&node, &names.keyframe_event)?
            .listener_builder()
            .create()
            .map_err(port)?;
        Ok(KeyframeConsumer {
            keyframes,
            streams: Vec::with_capacity(MAX_STREAMS),
            listener,
            stats: ConsumerStats::default(),
            _node: node,
        })
    }

    /// Hands every queued keyframe to `sink`; returns how many.
    ///
    /// A keyframe that fails [`check`] is refused and counted. Gaps in `keyframe_index` count
    /// as dropped within one publisher's stream; another publisher (a restarted loop) starts
    /// a new stream.
    pub fn drain(&mut self, sink: &mut dyn KeyframeSink) -> Result<usize, LoopError> {
        let mut n = 0;
        while let Some(sample) = self.keyframes.receive().map_err(port)? {
            let header = sample.user_header();
            let frame = match check(header, sample.payload()) {
                Ok(frame) => frame,
                Err(e) => {
                    self.stats.rejected += 1;
                    tracing::warn!("keyframe {} rejected: {e}", header.keyframe_index);
                    continue;
                }
            };
            self.stats.dropped += self.gap(sample.origin(), header.keyframe_index);
            self.stats.last_index = header.keyframe_index;
            sink.insert(header, &frame);
            self.stats.received += 1;
            n += 1;
        }
        Ok(n)
    }

    /// Keyframes missing before `index` in its publisher's stream. A stream counts from 1;
    /// an index that does not grow is a restarted stream.
    fn gap(&mut self, origin: iceoryx2::identifiers::UniquePublisherId, index: u64) -> u64 {
        let at = self.streams.iter().position(|(o, _)| *o == origin);
        let last = match at {
            Some(i) => std::mem::replace(&mut self.streams[i].1, index),
            None => {
                if self.streams.len() == MAX_STREAMS {
                    self.streams.remove(0);
                }
                self.streams.push((origin, index));
                0
            }
        };
        if index > last {
            index - last - 1
        } else {
            index.saturating_sub(1)
        }
    }

    /// Sleeps until the loop signals a keyframe or `timeout` passes.
    pub fn wait(&self, timeout: Duration) -> Result<(), LoopError> {
        self.listener.timed_wait(|_| {}, timeout).map_err(port)?;
        Ok(())
    }
}

/// Raises the calling thread's nice value (Linux: per thread); failures are only logged.
fn lower_priority(nice: i32) {
    // SAFETY: gettid and setpriority take plain integers and touch no memory of ours
    let rc = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, nice.clamp(0, 19))
    };
    if rc != 0 {
        tracing::warn!("could not lower the mapper thread's priority");
    }
}

/// What the mapper thread hands back: its counts and its sink.
pub type Finished = (ConsumerStats, Box<dyn KeyframeSink>);

/// A [`KeyframeConsumer`] on its own thread; [`MapperThread::finish`] stops it and returns
/// the sink with the consumer's counts.
pub struct MapperThread {
    stop: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<Result<Finished, String>>,
}

impl MapperThread {
    /// Starts the consumer and returns once it is subscribed (so no early keyframe is lost).
    pub fn spawn<S: Service + 'static>(
        names: &ServiceNames,
        buffer: usize,
        sink: Box<dyn KeyframeSink>,
    ) -> Result<Self, LoopError> {
        Self::spawn_niced::<S>(names, buffer, sink, 0)
    }

    /// As [`MapperThread::spawn`], with the thread's nice value raised by `nice` (0–19) so a
    /// busy mapper yields the CPU to the loop on a small machine.
    pub fn spawn_niced<S: Service + 'static>(
        names: &ServiceNames,
        buffer: usize,
        mut sink: Box<dyn KeyframeSink>,
        nice: i32,
    ) -> Result<Self, LoopError> {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = crossbeam_channel::bounded::<Result<(), String>>(1);
        let names = names.clone();
        let s = stop.clone();
        let handle = std::thread::Builder::new()
            .name("vantage-mapper".into())
            .spawn(move || {
                let mut consumer = match KeyframeConsumer::<S>::new(&names, buffer) {
                    Ok(c) => {
                        let _ = ready_tx.send(Ok(()));
                        c
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e.to_string()));
                        return Err(e.to_string());
                    }
                };
                if nice > 0 {
                    lower_priority(nice);
                }
                while !s.load(Ordering::Relaxed) {
                    consumer
                        .wait(Duration::from_millis(20))
                        .map_err(|e| e.to_string())?;
                    if consumer.drain(sink.as_mut()).map_err(|e| e.to_string())? == 0 {
                        sink.idle();
                    }
                }
                consumer.drain(sink.as_mut()).map_err(|e| e.to_string())?;
                Ok((consumer.stats, sink))
            })
            .map_err(|e| LoopError::Mapper(format!("spawning the mapper thread: {e}")))?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(MapperThread { stop, handle }),
            Ok(Err(e)) => Err(LoopError::Mapper(e)),
            Err(_) => Err(LoopError::Mapper("the mapper thread died at start".into())),
        }
    }

    pub fn finish(self) -> Result<Finished, LoopError> {
        self.stop.store(true, Ordering::Relaxed);
        self.handle
            .join()
            .map_err(|_| LoopError::Mapper("the mapper thread panicked".into()))?
            .map_err(LoopError::Mapper)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keyframe(quality: PoseQuality, t: [f32; 3]) -> (KeyframeHeader, Vec<u16>) {
        let (w, h) = (4, 2);
        let (len, _) = frame_layout(w, h, true);
        let frame = FrameHeader {
            pose_quality: quality as u32,
            ..FrameHeader::rgbd(
                w,
                h,
                Intrinsics::from_hfov(w, h, 1.2),
                Pose {
                    translation_m: t,
                    ..Pose::IDENTITY
                },
            )
        };
        let header = KeyframeHeader {
            frame,
            keyframe_index: 1,
            ..KeyframeHeader::default()
        };
        (header, vec![1000u16; len.div_ceil(2)])
    }

    #[test]
    fn a_keyframe_needs_a_decodable_frame_a_pose_and_a_near_camera() {
        fn bytes(p: &[u16]) -> &[u8] {
            bytemuck::cast_slice(p)
        }
        let (ok, p) = keyframe(PoseQuality::GroundTruth, [1.0, 0.0, -2.0]);
        assert!(check(&ok, bytes(&p)).is_ok());
        // without a pose, even a NaN one (a frame marked Invalid is not pose-checked), the
        // map cannot place it
        let (none, p) = keyframe(PoseQuality::Invalid, [f32::NAN, 0.0, 0.0]);
        let e = check(&none, bytes(&p)).unwrap_err();
        assert_eq!(e, Refused::NoPose);
        assert!(e.to_string().contains("pose_quality Invalid"), "{e}");
        let (far, p) = keyframe(PoseQuality::Estimated, [2e4, 0.0, 0.0]);
        assert!(matches!(
            check(&far, bytes(&p)),
            Err(Refused::TooFar { .. })
        ));
        let (ok, p) = keyframe(PoseQuality::Estimated, [0.0, 0.0, 0.0]);
        assert!(matches!(
            check(&ok, &bytes(&p)[..10]),
            Err(Refused::Frame(WireError::PayloadTooShort { .. }))
        ));
    }

    /// A hook that records what it saw, and what the wrapped sink held when it was called.
    struct Record(Vec<String>);
    impl SinkHook for Record {
        fn before_insert(&mut self, header: &KeyframeHeader, _: &FrameView) {
            self.0.push(format!("insert {}", header.keyframe_index));
        }
        fn after_idle(&mut self, inner: &mut dyn KeyframeSink) {
            let log = inner.as_any().downcast_ref::<PoseLog>().unwrap();
            self.0.push(format!("idle after {} poses", log.poses.len()));
        }
    }

    /// A wrapped sink is its inner sink to the owner (name, `as_any`), and its hook runs
    /// before each insert and after each idle, seeing the inner sink as it is then.
    #[test]
    fn a_wrapped_sink_is_its_inner_sink_with_the_hook_around_it() {
        let (header, p) = keyframe(PoseQuality::GroundTruth, [1.0, 0.0, -2.0]);
        let frame = FrameView::new(&header.frame, bytemuck::cast_slice(&p)).unwrap();
        let mut wrapped = Wrapped {
            inner: Box::new(PoseLog::default()) as Box<dyn KeyframeSink>,
            hook: Record(Vec::new()),
        };
        wrapped.insert(&header, &frame);
        wrapped.idle();
        wrapped.insert(&header, &frame);
        assert_eq!(wrapped.name(), "pose_log");
        assert_eq!(
            wrapped.hook.0,
            ["insert 1", "idle after 1 poses", "insert 1"]
        );
        let sink: Box<dyn KeyframeSink> = Box::new(wrapped);
        let log = sink.as_any().downcast_ref::<PoseLog>().unwrap();
        assert_eq!(log.poses.len(), 2);
        assert!(sink.as_any().downcast_ref::<Wrapped<Record>>().is_none());
    }
}
