//! The thread beside the loop that turns the tap's tick records into Rerun entities.

use crate::paths;
use crate::stream::Recording;
use rerun::components::ViewCoordinates;
use std::thread::JoinHandle;
use std::time::Duration;
use vantage_runtime::tap::{Received, TapReceiver, TapStats, TickRecord};
use vantage_sim_bridge::wire::Intrinsics;

/// Series names of the charts, in the order their values are logged.
const STAGES: [&str; 5] = [
    "capture ms",
    "inference ms",
    "reward ms",
    "publish ms",
    "tick ms",
];
const COUNTERS: [&str; 5] = [
    "deadline misses",
    "keyframes",
    "stale ticks",
    "rejected frames",
    "viewer dropped",
];
const SIFT: [&str; 2] = ["keypoints", "inliers"];

/// Names the series of the multi-series charts (once, static).
pub(crate) fn name_series(rec: &rerun::RecordingStream) {
    for (path, names) in [
        (paths::LATENCY, &STAGES[..]),
        (paths::COUNTERS, &COUNTERS[..]),
        (paths::SIFT, &SIFT[..]),
    ] {
        let _ = rec.log_static(
            path,
            &rerun::SeriesLines::new().with_names(names.iter().copied()),
        );
    }
}
/// The live path is re-sent every this many poses (the whole strip each time).
const TRAJECTORY_EVERY: usize = 10;
/// Keyframe thumbnails are this many times smaller than the frame.
pub(crate) const THUMBNAIL: u32 = 4;

/// The live path: the current episode's camera centres (a new episode starts a new strip).
#[derive(Default)]
struct Path {
    episode: Option<u64>,
    points: Vec<[f32; 3]>,
}

/// The logging thread; [`TickLogger::finish`] after the tap is dropped.
pub struct TickLogger {
    handle: JoinHandle<()>,
    counts: std::sync::Arc<vantage_runtime::tap::TapCounts>,
}

impl TickLogger {
    /// Starts logging what `rx` receives into `recording`.
    pub fn spawn(recording: &Recording, rx: TapReceiver) -> std::io::Result<Self> {
        let counts = rx.counts.clone();
        let recording = recording.clone();
        let handle = std::thread::Builder::new()
            .name("vantage-rerun".into())
            .spawn(move || {
                let mut path = Path::default();
                loop {
                    match rx.recv_timeout(Duration::from_millis(100)) {
                        Received::Record(r) => {
                            log(&recording, &r, &mut path, &rx);
                            rx.recycle(r);
                        }
                        Received::Nothing => {}
                        Received::Closed => break,
                    }
                }
            })?;
        Ok(TickLogger { handle, counts })
    }

    /// Waits for the records already queued (drop the tap first) and returns the counts.
    pub fn finish(self) -> TapStats {
        if self.handle.join().is_err() {
            tracing::error!("the Rerun logging thread panicked; the recording may be short");
        }
        self.counts.snapshot()
    }
}

pub(crate) fn pinhole(k: &Intrinsics, w: u32, h: u32, plane_m: f32) -> rerun::Pinhole {
    rerun::Pinhole::from_focal_length_and_resolution([k.fx, k.fy], [w as f32, h as f32])
        .with_principal_point([k.cx, k.cy])
        .with_camera_xyz(ViewCoordinates::RDF)
        .with_image_plane_distance(plane_m)
}

pub(crate) fn transform(p: &vantage_sim_bridge::wire::Pose) -> rerun::Transform3D {
    rerun::Transform3D::from_translation_rotation(
        p.translation_m,
        rerun::Quaternion::from_xyzw(p.rotation_xyzw),
    )
}

/// A box-filtered copy `factor` times smaller.
pub(crate) fn thumbnail(rgb: &[u8], w: u32, h: u32, factor: u32) -> (Vec<u8>, u32, u32) {
    let (tw, th) = ((w / factor).max(1), (h / factor).max(1));
    let mut out = Vec::with_capacity((tw * th * 3) as usize);
    for ty in 0..th {
        for tx in 0..tw {
            for c in 0..3 {
                let mut sum = 0u32;
                let mut n = 0u32;
                for y in ty * factor..((ty + 1) * factor).min(h) {
                    for x in tx * factor..((tx + 1) * factor).min(w) {
                        sum += rgb[((y * w + x) * 3 + c) as usize] as u32;
                        n += 1;
                    }
                }
                out.push((sum / n.max(1)) as u8);
            }
        }
    }
    (out, tw, th)
}

fn log(recording: &Recording, r: &TickRecord, path: &mut Path, rx: &TapReceiver) {
    let rec = &recording.rec;
    rec.set_time_sequence(paths::TICK, r.tick as i64);
    let t = &r.outcome.telemetry;
    // one entity per chart: a series per stage, per counter
    let _ = rec.log(
        paths::LATENCY,
        &rerun::Scalars::new(t.stage_ns.iter().map(|&ns| ns as f64 / 1e6)),
    );
    let _ = rec.log(
        paths::COUNTERS,
        &rerun::Scalars::new([
            t.deadline_misses as f64,
            t.keyframes as f64,
            t.stale_ticks as f64,
            t.rejected_frames as f64,
            rx.counts.snapshot().dropped as f64,
        ]),
    );
    let o = &r.outcome;
    if let Some(s) = &o.score {
        let _ = rec.log(paths::REWARD, &rerun::Scalars::single(s.reward as f64));
        let _ = rec.log(
            paths::SIFT,
            &rerun::Scalars::new([s.keypoints as f64, s.inliers as f64]),
        );
    }
    if let Some(a) = o.action {
        let _ = rec.log(paths::ACTION, &rerun::TextLog::new(a.name()));
    }
    if r.has_map {
        let _ = rec.log(
            paths::AGENT_MAP,
            &rerun::Image::from_rgb24(r.map.rgb.clone(), [r.map.side, r.map.side]),
        );
    }
    let Some(pose) = o.pose else {
        return;
    };
    let _ = rec.log(
        paths::COLLIDED,
        &rerun::Scalars::single(o.collided as u8 as f64),
    );
    let _ = rec.log(paths::CAMERA, &transform(&pose));
    if let Ok(mut l) = recording.latest.lock() {
        l.tick = r.tick;
        l.view = Some((pose, r.intrinsics, r.width, r.height));
    }
    if path.episode != Some(o.episode) {
        path.episode = Some(o.episode);
        path.points.clear();
    }
    path.points.push(pose.translation_m);
    if path.points.len() % TRAJECTORY_EVERY == 1 {
        let _ = rec.log(
            paths::TRAJECTORY,
            &rerun::LineStrips3D::new([path.points.as_slice()])
                .with_colors([rerun::Color::from_rgb(40, 90, 220)]),
        );
    }
    if !r.has_image {
        return;
    }
    let (w, h) = (r.width, r.height);
    let _ = rec.log(paths::CAMERA_IMAGE, &pinhole(&r.intrinsics, w, h, 0.5));
    let _ = rec.log(
        paths::CAMERA_IMAGE,
        &rerun::Image::from_rgb24(r.rgb.clone(), [w, h]),
    );
    if r.has_depth {
        let bytes: Vec<u8> = r.depth_mm.iter().flat_map(|d| d.to_le_bytes()).collect();
        let _ = rec.log(
            paths::CAMERA_DEPTH,
            &rerun::DepthImage::from_data_type_and_bytes(
                bytes,
                [w, h],
                rerun::ChannelDatatype::U16,
            )
            .with_meter(1000.0),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thumbnails_average_their_blocks() {
        // a 4×2 image: left half 0, right half 200 → a 2×1 thumbnail at factor 2
        let mut rgb = vec![0u8; 4 * 2 * 3];
        for y in 0..2 {
            for x in 2..4 {
                for c in 0..3 {
                    rgb[(y * 4 + x) * 3 + c] = 200;
                }
            }
        }
        let (t, w, h) = thumbnail(&rgb, 4, 2, 2);
        assert_eq!((w, h), (2, 1));
        assert_eq!(t, vec![0, 0, 0, 200, 200, 200]);
    }
}
