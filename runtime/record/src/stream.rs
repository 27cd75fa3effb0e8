//! The recording itself: a Rerun stream to a file and/or a running viewer.

use crate::{paths, RecordArgs, RecordError};
use std::sync::{Arc, Mutex};
use vantage_sim_bridge::wire::{Intrinsics, Pose};

/// Where the camera is now, for the mapper's thread to render the map from (set by the
/// tick logger, read about once a second).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Latest {
    pub tick: u64,
    pub view: Option<(Pose, Intrinsics, u32, u32)>,
}

/// A recording every thread of a run logs into (cheap to clone).
#[derive(Clone)]
pub struct Recording {
    pub(crate) rec: rerun::RecordingStream,
    pub(crate) image_every: u32,
    pub(crate) latest: Arc<Mutex<Latest>>,
}

fn open_error(what: impl std::fmt::Display, e: impl std::fmt::Display) -> RecordError {
    RecordError::Open {
        what: what.to_string(),
        message: e.to_string(),
    }
}

impl Recording {
    pub fn open(args: &RecordArgs, application: &'static str) -> Result<Self, RecordError> {
        let builder =
            rerun::RecordingStreamBuilder::new(crate::APPLICATION).recording_name(application);
        let rec = match (&args.rerun, &args.rerun_connect) {
            (Some(path), None) => builder
                .save(path)
                .map_err(|e| open_error(path.display(), e))?,
            (None, Some(addr)) => builder
                .connect_grpc_opts(addr.clone())
                .map_err(|e| open_error(addr, e))?,
            (Some(path), Some(addr)) => {
                let rec = builder
                    .buffered()
                    .map_err(|e| open_error("(buffered)", e))?;
                let file =
                    rerun::sink::FileSink::new(path).map_err(|e| open_error(path.display(), e))?;
                let uri = addr.parse().map_err(|e| {
                    open_error(
                        addr,
                        format!(
                            "{e}: give a proxy address such as {}",
                            crate::DEFAULT_CONNECT
                        ),
                    )
                })?;
                rec.set_sinks((file, rerun::sink::GrpcSink::new(uri)));
                rec
            }
            (None, None) => {
                return Err(open_error("(none)", "neither --rerun nor --rerun-connect"))
            }
        };
        // the world is y-up metres; cameras declare OpenCV axes in their pinholes
        rec.log_static(paths::WORLD, &rerun::ViewCoordinates::RIGHT_HAND_Y_UP())
            .map_err(|e| RecordError::Log(e.to_string()))?;
        crate::ticks::name_series(&rec);
        tracing::info!(
            "recording for Rerun: {}",
            match (&args.rerun, &args.rerun_connect) {
                (Some(p), None) => p.display().to_string(),
                (None, Some(a)) => a.clone(),
                (Some(p), Some(a)) => format!("{} and {a}", p.display()),
                (None, None) => unreachable!(),
            }
        );
        Ok(Recording {
            rec,
            image_every: args.rerun_image_every,
            latest: Arc::new(Mutex::new(Latest::default())),
        })
    }

    /// Every n-th frame's image is logged (keyframes always); 0 none.
    pub fn image_every(&self) -> u32 {
        self.image_every
    }

    /// The stream, for a caller's own entities.
    pub fn stream(&self) -> &rerun::RecordingStream {
        &self.rec
    }

    /// A scalar at `path` on timeline `timeline` at `step` (training updates, evaluation
    /// runs). Logging errors are reported once by the SDK and never stop a run.
    pub fn scalar(&self, timeline: &'static str, step: i64, path: &str, value: f64) {
        self.rec.set_time_sequence(timeline, step);
        let _ = self.rec.log(path, &rerun::Scalars::single(value));
    }

    /// An RGB8 image at `path` on timeline `timeline` at `step`.
    pub fn image(&self, timeline: &'static str, step: i64, path: &str, rgb: &[u8], w: u32, h: u32) {
        self.rec.set_time_sequence(timeline, step);
        let _ = self
            .rec
            .log(path, &rerun::Image::from_rgb24(rgb.to_vec(), [w, h]));
    }

    /// The whole path at once (after a run: the authoritative copy of what the live strip
    /// showed, which may have missed dropped ticks).
    pub fn trajectory(&self, tick: u64, poses: &[Pose]) {
        self.rec.set_time_sequence(paths::TICK, tick as i64);
        let points: Vec<[f32; 3]> = poses.iter().map(|p| p.translation_m).collect();
        let _ = self.rec.log(
            paths::TRAJECTORY,
            &rerun::LineStrips3D::new([points]).with_colors([rerun::Color::from_rgb(40, 90, 220)]),
        );
    }

    /// A camera at `entity`: its pose, pinhole (OpenCV axes) and RGB8 image.
    #[allow(clippy::too_many_arguments)]
    pub fn camera(
        &self,
        timeline: &'static str,
        step: i64,
        entity: &str,
        pose: &Pose,
        k: &Intrinsics,
        rgb: &[u8],
        (w, h): (u32, u32),
    ) {
        self.rec.set_time_sequence(timeline, step);
        let _ = self.rec.log(entity, &crate::ticks::transform(pose));
        let _ = self.rec.log(entity, &crate::ticks::pinhole(k, w, h, 0.15));
        let _ = self
            .rec
            .log(entity, &rerun::Image::from_rgb24(rgb.to_vec(), [w, h]));
    }

    /// A 3DGS map as Gaussian splats at [`paths::MAP`].
    pub fn splats(
        &self,
        timeline: &'static str,
        step: i64,
        g: &vantage_recon::gaussians::Gaussians,
    ) {
        self.rec.set_time_sequence(timeline, step);
        let _ = self.rec.log(paths::MAP, &crate::map::splats(g));
    }

    /// Waits until everything logged so far is written or sent.
    pub fn flush(&self) {
        if let Err(e) = self.rec.flush_blocking() {
            tracing::warn!("the Rerun recording did not flush: {e}");
        }
    }
}

/// A real-time run's recording: the tap the loop fills, the thread that logs it, and the
/// mapper sink's wrapper.
pub struct RunRecorder {
    recording: Recording,
    /// Until a loop on another thread takes it ([`RunRecorder::detach_tap`]).
    tap: Option<vantage_runtime::tap::Tap>,
    logger: crate::ticks::TickLogger,
}

impl RunRecorder {
    /// A recorder as `args` ask (`None` when they ask for none), its slots sized for
    /// `width × height` frames.
    pub fn start(
        args: &RecordArgs,
        application: &'static str,
        width: u32,
        height: u32,
    ) -> Result<Option<Self>, RecordError> {
        let Some(recording) = args.open(application)? else {
            return Ok(None);
        };
        let (tap, rx) = vantage_runtime::tap::tap(vantage_runtime::tap::TapConfig {
            image_every: recording.image_every,
            ..vantage_runtime::tap::TapConfig::for_frames(width, height)
        });
        let logger = crate::ticks::TickLogger::spawn(&recording, rx)
            .map_err(|e| open_error("(the logging thread)", e))?;
        Ok(Some(RunRecorder {
            recording,
            tap: Some(tap),
            logger,
        }))
    }

    pub fn recording(&self) -> &Recording {
        &self.recording
    }

    /// For `run_real_time` (`None` once detached).
    pub fn tap(&mut self) -> Option<&mut vantage_runtime::tap::Tap> {
        self.tap.as_mut()
    }

    /// The tap, for a loop on another thread (a training environment); the logger ends
    /// when that loop drops it.
    pub fn detach_tap(&mut self) -> Option<vantage_runtime::tap::Tap> {
        self.tap.take()
    }

    /// The mapper's sink, logging its map about once a second.
    pub fn wrap_sink(
        &self,
        sink: Box<dyn vantage_runtime::keyframes::consumer::KeyframeSink>,
    ) -> Box<dyn vantage_runtime::keyframes::consumer::KeyframeSink> {
        crate::map::MapLogger::wrap(sink, &self.recording)
    }

    /// After the run (and after a detached tap was dropped): drains the queue, logs the
    /// whole path (if any) and the final map at tick `last_tick`, flushes, and returns what
    /// the tap recorded and dropped.
    pub fn finish(
        self,
        last_tick: u64,
        trajectory: &[Pose],
        map: Option<(&mut vantage_recon::mapper::Mapper, u32)>,
    ) -> vantage_runtime::tap::TapStats {
        let RunRecorder {
            recording,
            tap,
            logger,
        } = self;
        drop(tap);
        let stats = logger.finish();
        if !trajectory.is_empty() {
            recording.trajectory(last_tick, trajectory);
        }
        if let Some((mapper, factor)) = map {
            if let Ok(mut l) = recording.latest.lock() {
                l.tick = last_tick;
            }
            crate::map::log_map(&recording, mapper, factor);
        }
        recording.flush();
        stats
    }
}
