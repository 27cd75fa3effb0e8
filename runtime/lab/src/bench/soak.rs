//! `vantage bench soak`: the loop in real time (10 Hz, 256², the 3DGS mapper on) against
//! `vantage sim` in another process over `ipc`, for minutes, while a seeded fault injector
//! works on it; then two processes killed in the middle of a file write. Writes a JSON
//! report and a PNG timeline (`docs/reliability.md` holds the figures).
//!
//! The injector, on its seeded schedule:
//! - SIGKILLs the camera source every `kill_every_s` and starts a new one;
//! - publishes malformed frames from a second publisher on the camera service, at
//!   `malformed_share` of the camera's frames, cycling through the [`Malformed`] kinds;
//! - publishes two keyframes of its own on the keyframe service (one whose depth is all
//!   invalid, one whose camera is absurdly far away);
//! - stalls the keyframe consumer for `stall_s` once.
//!
//! The loop and the mapper run in this process; RSS is sampled for it and for the
//! simulator. Every malformed frame sent must show up in the loop's rejection counts under
//! its reason: the report compares the two.

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use vantage_runtime::keyframes::consumer::{ConsumerStats, KeyframeSink, SinkHook, Wrapped};
use vantage_runtime::keyframes::splat::SplatMapperSink;
use vantage_runtime::onboard::{LoopCounters, Rejections};
use vantage_sim_bridge::child::ChildGuard;
use vantage_sim_bridge::wire::*;

#[derive(Debug, Clone, Serialize)]
pub struct SoakSettings {
    pub seconds: f64,
    pub width: u32,
    pub height: u32,
    pub rate_hz: f64,
    pub seed: u64,
    /// The camera source is killed after a pause drawn uniformly from this range, seconds.
    pub kill_every_s: (f64, f64),
    /// Share of the camera's frames the injector adds a malformed frame to.
    pub malformed_share: f64,
    /// How long the keyframe consumer is stalled, once, seconds.
    pub stall_s: f64,
    /// Also kill `vantage run` while it writes its report and `vantage train` while it
    /// writes a checkpoint, and check what is on disk.
    pub kills_mid_write: bool,
    /// The loop's `opencv_threads` (its default 1; 0: OpenCV's own, every core).
    pub opencv_threads: i32,
}

impl SoakSettings {
    /// The soak: ten minutes, a source kill every 30–90 s, 1 % malformed frames.
    pub fn full() -> Self {
        SoakSettings {
            seconds: 600.0,
            width: 256,
            height: 256,
            rate_hz: 10.0,
            seed: 0,
            kill_every_s: (30.0, 90.0),
            malformed_share: 0.01,
            stall_s: 5.0,
            kills_mid_write: true,
            opencv_threads: vantage_runtime::config::RunConfig::default().opencv_threads,
        }
    }

    /// One minute with every fault (what CI runs): kills every 15–25 s, 5 % malformed.
    pub fn quick() -> Self {
        SoakSettings {
            seconds: 60.0,
            kill_every_s: (15.0, 25.0),
            malformed_share: 0.05,
            ..Self::full()
        }
    }
}

/// The malformed frames the injector sends, one of each in turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Malformed {
    NanPose,
    NonUnitQuaternion,
    WrongSize,
    BackwardsTimestamp,
    TruncatedPayload,
    WrongProtocolVersion,
}

impl Malformed {
    pub const ALL: [Malformed; 6] = [
        Malformed::NanPose,
        Malformed::NonUnitQuaternion,
        Malformed::WrongSize,
        Malformed::BackwardsTimestamp,
        Malformed::TruncatedPayload,
        Malformed::WrongProtocolVersion,
    ];
}

/// Malformed frames sent, by kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Injected {
    pub nan_pose: u64,
    pub non_unit_quaternion: u64,
    pub wrong_size: u64,
    pub backwards_timestamp: u64,
    pub truncated_payload: u64,
    pub wrong_protocol_version: u64,
}

impl Injected {
    fn add(&mut self, k: Malformed) {
        *match k {
            Malformed::NanPose => &mut self.nan_pose,
            Malformed::NonUnitQuaternion => &mut self.non_unit_quaternion,
            Malformed::WrongSize => &mut self.wrong_size,
            Malformed::BackwardsTimestamp => &mut self.backwards_timestamp,
            Malformed::TruncatedPayload => &mut self.truncated_payload,
            Malformed::WrongProtocolVersion => &mut self.wrong_protocol_version,
        } += 1;
    }

    /// What the loop must have counted for these, reason by reason.
    pub fn expected(&self) -> Rejections {
        Rejections {
            version: self.wrong_protocol_version,
            pose: self.nan_pose + self.non_unit_quaternion,
            payload: self.truncated_payload,
            size: self.wrong_size,
            backwards: self.backwards_timestamp,
            ..Rejections::default()
        }
    }

    pub fn total(&self) -> u64 {
        self.expected().total()
    }
}

/// One kill of the camera source and the loop's recovery from it.
#[derive(Debug, Clone, Serialize)]
pub struct Restart {
    pub killed_at_s: f64,
    pub restarted_at_s: f64,
    /// The new source's first frame (its capture time).
    pub first_frame_at_s: Option<f64>,
    /// The first frame of the new source the loop accepted.
    pub accepted_at_s: Option<f64>,
    /// From the new source's first frame to the loop accepting one of its frames.
    pub recovery_ms: Option<f64>,
    /// From starting the new source process to the loop accepting one of its frames.
    pub restart_to_accept_ms: Option<f64>,
}

/// RSS of both processes, once a second, and what the map held then (it grows with the
/// keyframes until its capacity), so the loop's RSS can be read beside the map's size.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct RssSample {
    pub t_s: f64,
    pub loop_mib: f64,
    pub sim_mib: Option<f64>,
    /// The mapper's Gaussians and stored keyframes after its last idle step.
    pub map_gaussians: usize,
    pub map_keyframes: usize,
}

/// One tick's figures from the loop's telemetry, for the timeline.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TickSample {
    pub t_s: f64,
    pub deadline_misses: u64,
    pub rejected_frames: u64,
}

/// A deadline miss, traced from the telemetry of the tick before it and of the late tick:
/// whether the tick before ran long (its stages say where) or the loop woke late.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MissTrace {
    /// When the late tick started, seconds into the run.
    pub t_s: f64,
    pub tick: u64,
    /// Start to start, the tick before to the late one.
    pub gap_ms: f64,
    /// The tick before: capture, inference, reward, publish and the whole tick.
    pub before_stage_ms: [f64; 5],
    /// The late tick's own stages.
    pub late_stage_ms: [f64; 5],
}

/// A process killed mid-write, and what was on disk after.
#[derive(Debug, Clone, Serialize)]
pub struct KillCheck {
    pub what: String,
    /// The file the kill landed in the middle of.
    pub killed_writing: String,
    /// Files on disk after the kill (temp files of the killed writer not counted).
    pub files_checked: usize,
    /// Files that did not parse (must be empty).
    pub broken: Vec<String>,
    /// Temp files the killed writer left; the next run over the folder removes them.
    pub temps_left: usize,
    /// The rerun over the same folder finished, and (training) wrote the same log as an
    /// uninterrupted run.
    pub recovered: bool,
    pub note: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    pub machine: String,
    pub settings: SoakSettings,
    pub seconds: f64,
    /// The loop's own counters at the end of the run, its rejections by reason among them
    /// (the report copied six of them field by field before).
    pub counters: LoopCounters,
    /// `counters.deadline_misses` at ticks inside an outage: from a kill until one period
    /// after the loop took the new source's first frame.
    pub misses_in_outages: u64,
    pub misses_outside_outages: u64,
    /// The malformed frames the injector sent, by kind.
    pub injected: Injected,
    /// `counters.rejections` equal what the injector sent, reason by reason.
    pub rejections_match: bool,
    pub restarts: Vec<Restart>,
    pub recovery_p50_ms: Option<f64>,
    pub recovery_p99_ms: Option<f64>,
    pub restart_to_accept_p50_ms: Option<f64>,
    pub restart_to_accept_p99_ms: Option<f64>,
    /// The keyframe consumer's counts (the stall's losses are in `dropped`).
    pub mapper: Option<ConsumerStats>,
    /// Keyframes the injector sent (one with no valid depth, one with an absurd pose).
    pub stray_keyframes: u64,
    /// Gaussians the mapper removed because a step made them non-finite.
    pub mapper_repairs: u64,
    pub stall_s: f64,
    pub loop_rss_slope_mib_per_min: Option<f64>,
    pub sim_rss_slope_mib_per_min: Option<f64>,
    pub rss: Vec<RssSample>,
    pub timeline: Vec<TickSample>,
    /// Each deadline miss with the ticks around it.
    pub misses: Vec<MissTrace>,
    pub kills_mid_write: Vec<KillCheck>,
}

/// What the injector and the keyframe sink's hook share: a stall to make once (the
/// slow-consumer fault), and the map's size after the mapper's last idle step (for the RSS
/// samples).
#[derive(Default)]
struct SinkState {
    stall: Mutex<Option<Duration>>,
    gaussians: AtomicUsize,
    keyframes: AtomicUsize,
}

/// The keyframe sink's hook over a [`SinkState`].
struct SoakHook(Arc<SinkState>);

impl SinkHook for SoakHook {
    fn before_insert(&mut self, _: &KeyframeHeader, _: &FrameView) {
        if let Some(d) = self.0.stall.lock().map(|mut s| s.take()).unwrap_or(None) {
            std::thread::sleep(d);
        }
    }

    fn after_idle(&mut self, inner: &mut dyn KeyframeSink) {
        if let Some(m) = inner.as_any().downcast_ref::<SplatMapperSink>() {
            let m = &m.mapper;
            self.0.gaussians.store(m.gaussians.len(), Ordering::Relaxed);
            self.0.keyframes.store(m.keyframes.len(), Ordering::Relaxed);
        }
    }
}

/// No kill and no malformed frame in the run's last seconds, so each has been seen through
/// before the loop's last tick.
const END_QUIET_S: f64 = 5.0;

/// What the injector thread records; shared with the loop's thread.
#[derive(Default)]
struct Events {
    restarts: Vec<Restart>,
    injected: Injected,
    stray_keyframes: u64,
    rss: Vec<RssSample>,
    timeline: Vec<TickSample>,
    misses: Vec<MissTrace>,
}

fn rss_mib(pid: u32) -> Option<f64> {
    super::memory::rss_mib(&pid.to_string())
}

/// A frame of the loop's size, valid but for the one thing `kind` breaks.
fn malformed(kind: Malformed, (w, h): (u32, u32), sequence: u64) -> (FrameHeader, usize) {
    let (len, _) = frame_layout(w, h, true);
    let intrinsics = Intrinsics {
        fx: w as f32 / 2.0,
        fy: w as f32 / 2.0,
        cx: w as f32 / 2.0,
        cy: h as f32 / 2.0,
    };
    let mut header = FrameHeader {
        sequence,
        capture_timestamp_ns: monotonic_ns(),
        episode_id: 1,
        ..FrameHeader::rgbd(w, h, intrinsics, Pose::IDENTITY)
    };
    let mut len = len;
    match kind {
        Malformed::NanPose => header.world_from_camera.translation_m[1] = f32::NAN,
        Malformed::NonUnitQuaternion => {
            header.world_from_camera.rotation_xyzw = [0.0, 0.0, 0.0, 2.0]
        }
        Malformed::WrongSize => {
            let (l, d) = frame_layout(w / 2, h / 2, true);
            (header.width, header.height, header.depth_offset, len) = (w / 2, h / 2, d, l);
        }
        Malformed::BackwardsTimestamp => {
            header.capture_timestamp_ns = header.capture_timestamp_ns.saturating_sub(10_000_000_000)
        }
        Malformed::TruncatedPayload => len /= 2,
        Malformed::WrongProtocolVersion => header.protocol_version = PROTOCOL_VERSION + 90,
    }
    (header, len)
}

/// The soak's camera source: `vantage sim` in real time on `prefix`.
fn spawn_source(prefix: &str, s: &SoakSettings) -> Result<ChildGuard> {
    super::loop_rates::spawn_sim(prefix, (s.width, s.height), s.rate_hz)
}

/// Seconds since `t0` of a CLOCK_MONOTONIC time.
fn since(t0: u64, t: u64) -> f64 {
    (t as f64 - t0 as f64) / 1e9
}

fn percentile(v: &[f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut v = v.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    Some(v[i])
}

/// The start of a run the RSS slope leaves out: a fifth of it, at most a minute.
fn warm_up_s(s: &SoakSettings) -> f64 {
    (0.2 * s.seconds).min(60.0)
}

/// Least-squares slope of `(t_s, y)` after the first `warm_up_s`, per minute.
pub fn slope_per_min(points: &[(f64, f64)], warm_up_s: f64) -> Option<f64> {
    let p: Vec<_> = points.iter().filter(|(t, _)| *t >= warm_up_s).collect();
    if p.len() < 3 {
        return None;
    }
    let n = p.len() as f64;
    let mt = p.iter().map(|(t, _)| t).sum::<f64>() / n;
    let my = p.iter().map(|(_, y)| y).sum::<f64>() / n;
    let sxy: f64 = p.iter().map(|(t, y)| (t - mt) * (y - my)).sum();
    let sxx: f64 = p.iter().map(|(t, _)| (t - mt).powi(2)).sum();
    (sxx > 0.0).then(|| sxy / sxx * 60.0)
}

/// The injector: kills and restarts the source, sends malformed frames and stray
/// keyframes, triggers the stall, samples RSS and the loop's telemetry, until `stop`.
fn inject(
    s: &SoakSettings,
    prefix: &str,
    t0: u64,
    mut source: ChildGuard,
    events: &Mutex<Events>,
    sink: &SinkState,
    stop: &AtomicBool,
) -> Result<()> {
    use iceoryx2::prelude::*;
    let names = ServiceNames::with_prefix(prefix);
    let node = vantage_sim_bridge::node::node::<ipc::Service>()?;
    let frames = open_frame_service(&node, &names.frames)?
        .publisher_builder()
        .initial_max_slice_len(frame_layout(s.width, s.height, true).0)
        .create()
        .context("the injector's frame publisher")?;
    let telemetry = open_telemetry_service(&node, &names.telemetry)?
        .subscriber_builder()
        .buffer_size(TELEMETRY_BUFFER)
        .create()
        .context("the injector's telemetry subscriber")?;
    let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
    let period = 1.0 / s.rate_hz;
    let kill_after = |rng: &mut ChaCha8Rng| rng.random_range(s.kill_every_s.0..=s.kill_every_s.1);
    let mut next_kill = kill_after(&mut rng);
    let keyframes_at = 0.3 * s.seconds;
    let stall_at = 0.5 * s.seconds;
    let (mut keyframes_sent, mut stalled) = (false, false);
    // the stray keyframes' ports, held to the end: a busy mapper thread may read them late,
    // and the samples a gone publisher sent are not kept for certain
    let mut stray_ports = None;
    let mut next_frame_slot = 1.0;
    let mut next_sample = 0.0;
    let mut kind = 0usize;
    let mut sequence = 1_000_000_000u64;
    // a backwards frame is only malformed while a stream runs: once the loop has seen a
    // source go quiet it takes any time as the new stream's start. So none is sent from a
    // kill until the telemetry shows the loop taking frames again (or before the first)
    let mut stream_running = false;
    let mut restarted_at = 0.0f64;
    let (mut misses_seen, mut previous) = (0u64, None);
    while !stop.load(Ordering::Relaxed) {
        let now = since(t0, monotonic_ns());
        if now >= next_kill && now < s.seconds - END_QUIET_S {
            let killed_at = now;
            source.kill_now();
            stream_running = false;
            let new = spawn_source(prefix, s)?;
            restarted_at = since(t0, monotonic_ns());
            source = new;
            events.lock().unwrap().restarts.push(Restart {
                killed_at_s: killed_at,
                restarted_at_s: restarted_at,
                first_frame_at_s: None,
                accepted_at_s: None,
                recovery_ms: None,
                restart_to_accept_ms: None,
            });
            next_kill = restarted_at + kill_after(&mut rng);
        }
        if now >= next_frame_slot {
            next_frame_slot += period;
            // none in the last seconds: a frame sent after the loop's last tick read its
            // queue would count as sent and never as rejected
            if rng.random_bool(s.malformed_share) && now < s.seconds - END_QUIET_S {
                let mut k = Malformed::ALL[kind % Malformed::ALL.len()];
                if k == Malformed::BackwardsTimestamp && !stream_running {
                    kind += 1;
                    k = Malformed::ALL[kind % Malformed::ALL.len()];
                }
                kind += 1;
                sequence += 1;
                let (header, len) = malformed(k, (s.width, s.height), sequence);
                let mut sample = frames.loan_slice_uninit(len)?.write_from_fn(|i| i as u8);
                *sample.user_header_mut() = header;
                sample.send()?;
                events.lock().unwrap().injected.add(k);
            }
        }
        if !keyframes_sent && now >= keyframes_at {
            keyframes_sent = true;
            let (sent, ports) = stray_keyframes(&node, &names, (s.width, s.height))?;
            stray_ports = Some(ports);
            events.lock().unwrap().stray_keyframes += sent;
        }
        if !stalled && now >= stall_at {
            stalled = true;
            *sink.stall.lock().unwrap() = Some(Duration::from_secs_f64(s.stall_s));
        }
        while let Some(t) = telemetry.receive()? {
            let t = *t;
            let t_s = since(t0, t.timestamp_ns);
            if t.deadline_misses > misses_seen {
                misses_seen = t.deadline_misses;
                let ms = |ns: &[u64; 5]| ns.map(|v| v as f64 / 1e6);
                events.lock().unwrap().misses.push(MissTrace {
                    t_s,
                    tick: t.tick,
                    gap_ms: previous.map_or(f64::NAN, |p: Telemetry| {
                        t.timestamp_ns.saturating_sub(p.timestamp_ns) as f64 / 1e6
                    }),
                    before_stage_ms: previous.map_or([f64::NAN; 5], |p| ms(&p.stage_ns)),
                    late_stage_ms: ms(&t.stage_ns),
                });
            }
            previous = Some(t);
            if t.flags & telemetry_flags::FRAME != 0 && t_s > restarted_at + 1.0 {
                stream_running = true;
            }
            events.lock().unwrap().timeline.push(TickSample {
                t_s,
                deadline_misses: t.deadline_misses,
                rejected_frames: t.rejected_frames,
            });
        }
        if now >= next_sample {
            next_sample += 1.0;
            let sample = RssSample {
                t_s: now,
                loop_mib: rss_mib(std::process::id()).unwrap_or(f64::NAN),
                sim_mib: rss_mib(source.0.id()),
                map_gaussians: sink.gaussians.load(Ordering::Relaxed),
                map_keyframes: sink.keyframes.load(Ordering::Relaxed),
            };
            events.lock().unwrap().rss.push(sample);
        }
        if let Some(status) = source.exited() {
            bail!("the camera source exited by itself ({status}): see its output above");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // the run is over: the mapper has read the stray keyframes or never will
    drop(stray_ports);
    Ok(())
}

/// Two keyframes on the keyframe service from a second publisher: one whose depth is all
/// invalid (0; the wire's depth is u16 millimetres, so NaN cannot be sent) and one whose
/// camera is 10²⁰ m away. Returns how many were sent, and the ports that sent them (for the
/// caller to keep until the mapper has read them).
fn stray_keyframes(
    node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    names: &ServiceNames,
    (w, h): (u32, u32),
) -> Result<(u64, StrayPorts)> {
    let (len, _) = frame_layout(w, h, true);
    let publisher = open_keyframe_service(node, &names.keyframes)?
        .publisher_builder()
        .initial_max_slice_len(len)
        .create()
        .context("the injector's keyframe publisher")?;
    let notifier = open_keyframe_event(node, &names.keyframe_event)?
        .notifier_builder()
        .create()
        .context("the injector's keyframe notifier")?;
    let mut sent = 0;
    for (index, x) in [(1u64, 0.0f32), (2, 1.0e20)] {
        let (mut frame, _) = malformed(Malformed::NanPose, (w, h), index);
        frame.world_from_camera = Pose::IDENTITY;
        frame.world_from_camera.translation_m[0] = x;
        let header = KeyframeHeader {
            frame,
            keyframe_index: index,
            ..KeyframeHeader::default()
        };
        // colour a gradient, depth all 0 (invalid)
        let colour = (w * h * 3) as usize;
        let mut sample = publisher.loan_slice_uninit(len)?.write_from_fn(|i| {
            if i < colour {
                (i % 251) as u8
            } else {
                0
            }
        });
        *sample.user_header_mut() = header;
        sample.send()?;
        sent += 1;
    }
    notifier.notify()?;
    Ok((sent, (publisher, notifier)))
}

/// The injector's keyframe publisher and notifier.
type StrayPorts = (
    iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, [u8], KeyframeHeader>,
    iceoryx2::port::notifier::Notifier<iceoryx2::prelude::ipc::Service>,
);

/// Runs the soak; `work` holds the kill-mid-write runs' folders (default: a temp folder,
/// removed after).
pub fn run(s: &SoakSettings, work: Option<&Path>) -> Result<SoakReport> {
    let tmp = tempfile::tempdir()?;
    let work = work.unwrap_or(tmp.path());
    let prefix = format!("vantage-bench/soak/{}", std::process::id());
    let source = spawn_source(&prefix, s)?;
    let row = super::loop_rates::RowSetup {
        size: (s.width, s.height),
        rate_hz: s.rate_hz,
        seconds: s.seconds,
        mapper: true,
    };
    let mut config = row.default_config(prefix.clone());
    config.source.on_missing = vantage_runtime::config::OnMissingSource::Wait;
    config.opencv_threads = s.opencv_threads;
    let shared = Arc::new(SinkState::default());
    let sink = super::loop_rates::mapper_sink(true, &config)
        .map(|inner| Wrapped::boxed(inner, SoakHook(shared.clone())));
    let events = Arc::new(Mutex::new(Events::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let t0 = monotonic_ns();
    let injector = {
        let (s, prefix, events, shared, stop) = (
            s.clone(),
            prefix.clone(),
            events.clone(),
            shared.clone(),
            stop.clone(),
        );
        std::thread::Builder::new()
            .name("vantage-soak-injector".into())
            .spawn(move || inject(&s, &prefix, t0, source, &events, &shared, &stop))?
    };
    // the loop's side of each restart: the first frame of a new stream (its sequence starts
    // again), kept in a buffer sized up front so `on_frame` never allocates
    let mut streams: Vec<(u64, u64, u64)> = Vec::with_capacity(4096);
    let mut last_sequence = 0u64;
    let period_ns = (1e9 / s.rate_hz) as u64;
    let started = Instant::now();
    let result = vantage_runtime::run::run_real_time::<iceoryx2::prelude::ipc::Service>(
        &config,
        sink,
        &AtomicBool::new(false),
        false,
        None,
        |frame, _| {
            let h = frame.header;
            if h.sequence < last_sequence && streams.len() < streams.capacity() {
                // capture time of the stream's first frame (the frames are a period apart)
                let first = h
                    .capture_timestamp_ns
                    .saturating_sub(h.sequence.saturating_sub(1) * period_ns);
                streams.push((monotonic_ns(), first, h.sequence));
            }
            last_sequence = h.sequence;
        },
    );
    stop.store(true, Ordering::Relaxed);
    let injected = injector
        .join()
        .map_err(|_| anyhow::anyhow!("the injector thread panicked"))?;
    let summary = result.context("the loop under the soak")?;
    injected.context("the fault injector")?;
    let seconds = started.elapsed().as_secs_f64();
    let mut ev = std::mem::take(&mut *events.lock().unwrap());

    // match the loop's new streams to the restarts, in order
    for (r, &(accepted, first, _)) in ev.restarts.iter_mut().zip(&streams) {
        r.first_frame_at_s = Some(since(t0, first));
        r.accepted_at_s = Some(since(t0, accepted));
        r.recovery_ms = Some((accepted as f64 - first as f64) / 1e6);
        r.restart_to_accept_ms = Some((since(t0, accepted) - r.restarted_at_s) * 1e3);
    }
    let outages: Vec<(f64, f64)> = ev
        .restarts
        .iter()
        .map(|r| {
            let end = r.accepted_at_s.unwrap_or(f64::INFINITY) + 1.0 / s.rate_hz;
            (r.killed_at_s, end)
        })
        .collect();
    let (mut inside, mut outside, mut last) = (0, 0, 0);
    for t in &ev.timeline {
        let new = t.deadline_misses.saturating_sub(last);
        last = t.deadline_misses;
        if outages.iter().any(|(a, b)| t.t_s >= *a && t.t_s <= *b) {
            inside += new;
        } else {
            outside += new;
        }
    }
    let recovery: Vec<f64> = ev.restarts.iter().filter_map(|r| r.recovery_ms).collect();
    let to_accept: Vec<f64> = ev
        .restarts
        .iter()
        .filter_map(|r| r.restart_to_accept_ms)
        .collect();
    let warm_up = warm_up_s(s);
    let loop_rss: Vec<(f64, f64)> = ev.rss.iter().map(|r| (r.t_s, r.loop_mib)).collect();
    // the simulator's RSS over its longest life (each restart starts a new process)
    let sim_rss = {
        let mut cuts: Vec<f64> = vec![0.0];
        cuts.extend(ev.restarts.iter().map(|r| r.restarted_at_s));
        cuts.push(f64::INFINITY);
        cuts.windows(2)
            .map(|w| {
                ev.rss
                    .iter()
                    .filter(|r| r.t_s > w[0] + warm_up.min(10.0) && r.t_s < w[1])
                    .filter_map(|r| Some((r.t_s, r.sim_mib?)))
                    .collect::<Vec<_>>()
            })
            .max_by_key(|v| v.len())
            .unwrap_or_default()
    };
    let (mapper, mapper_repairs) = match &summary.sink {
        Some(sink) => {
            let repairs = sink
                .as_any()
                .downcast_ref::<vantage_runtime::keyframes::splat::SplatMapperSink>()
                .map_or(0, |m| m.mapper.stats.diverged);
            (summary.mapper, repairs)
        }
        None => (summary.mapper, 0),
    };
    let c = summary.counters;
    let kills_mid_write = if s.kills_mid_write {
        vec![
            kill_run_mid_report(work, s)?,
            kill_train_mid_checkpoint(work)?,
        ]
    } else {
        Vec::new()
    };
    Ok(SoakReport {
        machine: super::machine(),
        settings: s.clone(),
        seconds,
        counters: c,
        misses_in_outages: inside,
        misses_outside_outages: outside,
        rejections_match: c.rejections == ev.injected.expected()
            && c.rejected_frames == ev.injected.total(),
        injected: ev.injected,
        recovery_p50_ms: percentile(&recovery, 0.5),
        recovery_p99_ms: percentile(&recovery, 0.99),
        restart_to_accept_p50_ms: percentile(&to_accept, 0.5),
        restart_to_accept_p99_ms: percentile(&to_accept, 0.99),
        restarts: std::mem::take(&mut ev.restarts),
        mapper,
        stray_keyframes: ev.stray_keyframes,
        mapper_repairs,
        stall_s: s.stall_s,
        loop_rss_slope_mib_per_min: slope_per_min(&loop_rss, warm_up),
        sim_rss_slope_mib_per_min: slope_per_min(&sim_rss, 0.0),
        rss: ev.rss,
        timeline: ev.timeline,
        misses: ev.misses,
        kills_mid_write,
    })
}

/// Starts `cmd` with the fault point armed for `file`, waits until it pauses there, and
/// SIGKILLs it. Errors if it exits or never reaches the point within `within`.
fn kill_at_fault_point(mut cmd: Command, file: &str, within: Duration) -> Result<()> {
    let mut child = ChildGuard(
        cmd.env("VANTAGE_FAULT_PAUSE_BEFORE_RENAME", file)
            .stderr(Stdio::piped())
            .stdout(Stdio::null())
            .spawn()
            .context("starting the process to kill mid-write")?,
    );
    let stderr = child.0.stderr.take().context("its stderr")?;
    let (tx, rx) = crossbeam_channel::bounded(1);
    std::thread::spawn(move || {
        use std::io::BufRead;
        let mut tail = Vec::new();
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if line.starts_with("fault point: paused") {
                let _ = tx.send(Ok(()));
                return;
            }
            tail.push(line);
            if tail.len() > 20 {
                tail.remove(0);
            }
        }
        let _ = tx.send(Err(tail.join("\n")));
    });
    match rx.recv_timeout(within) {
        Ok(Ok(())) => {
            child.kill_now();
            Ok(())
        }
        Ok(Err(tail)) => bail!("it exited before writing {file}:\n{tail}"),
        Err(_) => bail!("it did not reach the write of {file} within {within:?}"),
    }
}

/// Every file below `dir` that is not a writer's temp file, and whether it parses (JSON,
/// JSONL, TOML, PLY, PNG, a checkpoint pair; other files need only be readable).
fn check_files(dir: &Path) -> (usize, Vec<String>, usize) {
    let (mut checked, mut broken, mut temps) = (0, Vec::new(), 0);
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            if name.starts_with('.') && name.contains(".tmp-") {
                temps += 1;
                continue;
            }
            checked += 1;
            if let Err(why) = parses(&p) {
                broken.push(format!("{}: {why}", p.display()));
            }
        }
    }
    (checked, broken, temps)
}

fn parses(p: &Path) -> Result<(), String> {
    let bytes = std::fs::read(p).map_err(|e| e.to_string())?;
    let text = || std::str::from_utf8(&bytes).map_err(|e| e.to_string());
    match p.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "json" if p.file_name().is_some_and(|n| n == "policy.json") => {
            vantage_policy::checkpoint::load(p)
                .map(drop)
                .map_err(|e| e.to_string())
        }
        "json" => serde_json::from_slice::<serde_json::Value>(&bytes)
            .map(drop)
            .map_err(|e| e.to_string()),
        "jsonl" => text()?.lines().try_for_each(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .map(drop)
                .map_err(|e| e.to_string())
        }),
        "toml" => toml::from_str::<toml::Value>(text()?)
            .map(drop)
            .map_err(|e| e.to_string()),
        "ply" => vantage_recon::ply::read(&bytes, 1 << 20)
            .map(drop)
            .map_err(|e| e.to_string()),
        "png" => image::load_from_memory(&bytes)
            .map(drop)
            .map_err(|e| e.to_string()),
        _ => Ok(()),
    }
}

/// `vantage run` killed while it writes the last file of its report (the map, after
/// `summary.json` and `latency.txt`), then run again over the same folder.
fn kill_run_mid_report(work: &Path, s: &SoakSettings) -> Result<KillCheck> {
    let exe = std::env::current_exe()?;
    let dir = work.join("run-report");
    let prefix = format!("vantage-bench/soak-report/{}", std::process::id());
    let _sim = spawn_source(&prefix, s)?;
    let run = || {
        let mut c = Command::new(&exe);
        c.args([
            "run",
            "--prefix",
            &prefix,
            "--seconds",
            "3",
            "--policy",
            "frontier",
        ])
        .args(["--set", "mapper.enabled=true", "--set", "mapper.map=true"])
        .args(["--set", "source.wait_s=60"])
        .arg("--output")
        .arg(&dir)
        .env("RUST_LOG", "warn");
        c
    };
    kill_at_fault_point(run(), "map.ply", Duration::from_secs(180))?;
    let (files_checked, broken, temps_left) = check_files(&dir);
    let status = run().stdout(Stdio::null()).status()?;
    let (_, broken_after, temps_after) = check_files(&dir);
    let recovered = status.success()
        && broken_after.is_empty()
        && temps_after == 0
        && dir.join("summary.json").exists();
    Ok(KillCheck {
        what: "vantage run --output".into(),
        killed_writing: "map.ply".into(),
        files_checked,
        broken,
        temps_left,
        recovered,
        note: format!(
            "rerun over the folder: exit {status}, {} broken files and {temps_after} temp files after it",
            broken_after.len()
        ),
    })
}

/// The training run of `tests` (the resume test's): PPO on a trivial task, a checkpoint
/// every 2 updates, 6 updates.
fn train_command(exe: &Path, out: &Path, resume: bool) -> Command {
    let mut c = Command::new(exe);
    c.args([
        "train",
        "--reward",
        "progress",
        "--scenes",
        "procedural:0..4",
    ])
    .args(["--steps", "768", "--envs", "2", "--seed", "11"])
    .args([
        "--set",
        "episode_steps=32",
        "--set",
        "episodes_per_update=2",
    ])
    .args([
        "--set",
        "checkpoint_every=2",
        "--set",
        "width=32",
        "--set",
        "height=32",
    ])
    .args(["--set", "net.obs_width=16", "--set", "net.obs_height=16"])
    .args(["--set", "ppo.learning_rate=0.002"])
    .arg("--out")
    .arg(out)
    .env("RUST_LOG", "warn")
    .stdout(Stdio::null());
    if resume {
        c.arg("--resume");
    }
    c
}

/// `vantage train` killed while it writes its second checkpoint's `state.json`, resumed,
/// and compared with an uninterrupted run.
fn kill_train_mid_checkpoint(work: &Path) -> Result<KillCheck> {
    let exe = std::env::current_exe()?;
    let whole = work.join("train-whole");
    let split = work.join("train-killed");
    for d in [&whole, &split] {
        if d.exists() {
            std::fs::remove_dir_all(d)?;
        }
    }
    let status = train_command(&exe, &whole, false).status()?;
    if !status.success() {
        bail!("the uninterrupted training run failed ({status})");
    }
    kill_at_fault_point(
        train_command(&exe, &split, false),
        "state.json#2",
        Duration::from_secs(300),
    )?;
    let (files_checked, broken, temps_left) = check_files(&split);
    let status = train_command(&exe, &split, true).status()?;
    let log = |d: &Path| -> Result<Vec<_>> {
        Ok(crate::train::log::read_history(&d.join("log.jsonl"))?
            .iter()
            .map(|h| h.without_timing())
            .collect())
    };
    let same = status.success() && log(&whole)? == log(&split)?;
    let weights = |d: &Path| std::fs::read(d.join("policy.safetensors")).ok();
    let same_weights = weights(&whole).is_some() && weights(&whole) == weights(&split);
    Ok(KillCheck {
        what: "vantage train --out".into(),
        killed_writing: "state.json (second checkpoint)".into(),
        files_checked,
        broken,
        temps_left,
        recovered: same && same_weights,
        note: format!(
            "resumed: exit {status}; log equal to the uninterrupted run's: {same}; final weights equal: {same_weights}"
        ),
    })
}

pub fn table(r: &SoakReport) -> String {
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
    let mut s = format!(
        "machine: {}; {:.0} s at {} Hz, {}x{}, mapper on, opencv_threads {}\n",
        r.machine,
        r.seconds,
        r.settings.rate_hz,
        r.settings.width,
        r.settings.height,
        r.settings.opencv_threads
    );
    s += &format!(
        "ticks {}  frames {}  keyframes {}  deadline misses {} ({} in outages, {} outside)\n",
        r.counters.ticks,
        r.counters.frames,
        r.counters.keyframes,
        r.counters.deadline_misses,
        r.misses_in_outages,
        r.misses_outside_outages
    );
    s += &format!(
        "malformed frames sent {}, rejected {} — by reason equal: {}\n  sent {:?}\n  rejected {:?}\n",
        r.injected.total(),
        r.counters.rejections.total(),
        r.rejections_match,
        r.injected,
        r.counters.rejections
    );
    s += &format!(
        "source kills {}  losses seen {}  recovery after the new source's first frame p50 {} ms p99 {} ms; restart to first accepted frame p50 {} ms p99 {} ms\n",
        r.restarts.len(),
        r.counters.source_losses,
        opt(r.recovery_p50_ms),
        opt(r.recovery_p99_ms),
        opt(r.restart_to_accept_p50_ms),
        opt(r.restart_to_accept_p99_ms)
    );
    if let Some(m) = &r.mapper {
        s += &format!(
            "mapper: received {} keyframes, dropped {} (a {:.0} s stall), refused {} (of {} stray); {} Gaussians repaired\n",
            m.received, m.dropped, r.stall_s, m.rejected, r.stray_keyframes, r.mapper_repairs
        );
    }
    let warm_up = warm_up_s(&r.settings);
    if let (Some(a), Some(b)) = (r.rss.iter().find(|x| x.t_s >= warm_up), r.rss.last()) {
        s += &format!(
            "the map from {:.0} s to the end: {} → {} Gaussians, {} → {} keyframes stored; the loop's RSS {:.1} → {:.1} MiB\n",
            a.t_s, a.map_gaussians, b.map_gaussians, a.map_keyframes, b.map_keyframes, a.loop_mib, b.loop_mib
        );
    }
    s += &format!(
        "RSS slope after warm-up: loop {} MiB/min, simulator {} MiB/min\n",
        r.loop_rss_slope_mib_per_min
            .map_or("-".into(), |v| format!("{v:+.3}")),
        r.sim_rss_slope_mib_per_min
            .map_or("-".into(), |v| format!("{v:+.3}")),
    );
    for m in &r.misses {
        let f = |v: &[f64; 5]| v.map(|x| format!("{x:.1}")).join("/");
        s += &format!(
            "miss at {:.1} s (tick {}): {:.1} ms after the tick before, which took {} ms (capture/inference/reward/publish/whole); the late tick {} ms\n",
            m.t_s,
            m.tick,
            m.gap_ms,
            f(&m.before_stage_ms),
            f(&m.late_stage_ms)
        );
    }
    for k in &r.kills_mid_write {
        s += &format!(
            "killed mid-write: {} ({}): {} files checked, {} broken, {} temp files left; recovered: {} — {}\n",
            k.what,
            k.killed_writing,
            k.files_checked,
            k.broken.len(),
            k.temps_left,
            k.recovered,
            k.note
        );
    }
    s
}

/// The timeline: RSS of both processes, and the loop's cumulative misses and rejections,
/// with the kills marked as a step count.
pub fn plot(path: &Path, r: &SoakReport) -> Result<()> {
    use crate::chart::{Axis, Panel};
    let kills: Vec<(f64, f64)> = {
        let mut v = vec![(0.0, 0.0)];
        for (i, k) in r.restarts.iter().enumerate() {
            v.push((k.killed_at_s, i as f64));
            v.push((k.killed_at_s, i as f64 + 1.0));
        }
        v.push((r.seconds, r.restarts.len() as f64));
        v
    };
    let panels = [
        Panel {
            title: "resident memory".into(),
            x: Axis::linear("seconds"),
            y: Axis::linear("MiB"),
            lines: vec![
                (
                    "loop + mapper".into(),
                    r.rss.iter().map(|x| (x.t_s, x.loop_mib)).collect(),
                ),
                (
                    "simulator".into(),
                    r.rss
                        .iter()
                        .filter_map(|x| Some((x.t_s, x.sim_mib?)))
                        .collect(),
                ),
            ],
        },
        Panel {
            title: "faults and the loop's counts (cumulative)".into(),
            x: Axis::linear("seconds"),
            y: Axis::linear("count"),
            lines: vec![
                (
                    "rejected frames".into(),
                    r.timeline
                        .iter()
                        .map(|t| (t.t_s, t.rejected_frames as f64))
                        .collect(),
                ),
                (
                    "deadline misses".into(),
                    r.timeline
                        .iter()
                        .map(|t| (t.t_s, t.deadline_misses as f64))
                        .collect(),
                ),
                ("source kills".into(), kills),
            ],
        },
        Panel {
            title: "the map (the loop's RSS grows with it)".into(),
            x: Axis::linear("seconds"),
            y: Axis::linear("count"),
            lines: vec![
                (
                    "Gaussians / 100".into(),
                    r.rss
                        .iter()
                        .map(|x| (x.t_s, x.map_gaussians as f64 / 100.0))
                        .collect(),
                ),
                (
                    "keyframes stored".into(),
                    r.rss
                        .iter()
                        .map(|x| (x.t_s, x.map_keyframes as f64))
                        .collect(),
                ),
            ],
        },
    ];
    crate::chart::multi_png(path, &panels, 3)
}

/// Where `vantage bench soak` writes, by default.
pub fn default_output(quick: bool) -> PathBuf {
    PathBuf::from(if quick {
        "target/bench-soak-quick.json"
    } else {
        "docs/bench-soak.json"
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_malformed_kind_breaks_exactly_the_field_the_loop_counts_it_under() {
        let size = (32, 32);
        for k in Malformed::ALL {
            let (header, len) = malformed(k, size, 5);
            let payload = vec![0u8; len];
            let view = FrameView::new(&header, &payload);
            let mut one = Injected::default();
            one.add(k);
            let want = one.expected();
            match k {
                Malformed::WrongSize => {
                    assert!(view.is_ok() && (header.width, header.height) != size)
                }
                Malformed::BackwardsTimestamp => {
                    assert!(view.is_ok() && header.capture_timestamp_ns < monotonic_ns())
                }
                _ => assert!(view.is_err(), "{k:?}"),
            }
            assert_eq!(want.total(), 1, "{k:?}");
        }
        // unbroken, the template is a frame the loop takes
        let (mut header, len) = malformed(Malformed::NanPose, size, 5);
        header.world_from_camera = Pose::IDENTITY;
        assert!(FrameView::new(&header, &vec![0u8; len]).is_ok());
    }

    #[test]
    fn the_rss_slope_ignores_the_warm_up_and_reads_per_minute() {
        let pts: Vec<(f64, f64)> = (0..120)
            .map(|t| {
                (
                    t as f64,
                    if t < 30 {
                        10.0 * t as f64
                    } else {
                        300.0 + t as f64 / 60.0
                    },
                )
            })
            .collect();
        let slope = slope_per_min(&pts, 30.0).unwrap();
        assert!((slope - 1.0).abs() < 1e-9, "{slope}");
        assert_eq!(slope_per_min(&pts[..2], 0.0), None);
    }
}
