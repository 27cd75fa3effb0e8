//! The 3DGS map in the recording: a keyframe sink that wraps the mapper's and, on the
//! mapper's thread (never the loop's), logs the map as Gaussian splats and its render at the
//! camera's latest pose about once a second.

use crate::paths;
use crate::stream::Recording;
use std::time::{Duration, Instant};
use vantage_recon::gaussians::sigmoid;
use vantage_recon::mapper::rgb_to_u8;
use vantage_runtime::keyframes::consumer::{KeyframeSink, SinkHook, Wrapped};
use vantage_runtime::keyframes::splat::camera_of;
use vantage_sim_bridge::wire::{FrameView, KeyframeHeader};

/// How often the map is logged.
pub const MAP_EVERY: Duration = Duration::from_secs(1);

/// The hook that logs a wrapped sink's keyframes, and its map (when it has one), into the
/// recording.
pub struct MapLogger {
    recording: Recording,
    last: Option<Instant>,
}

impl MapLogger {
    pub fn wrap(inner: Box<dyn KeyframeSink>, recording: &Recording) -> Box<dyn KeyframeSink> {
        Wrapped::boxed(
            inner,
            MapLogger {
                recording: recording.clone(),
                last: None,
            },
        )
    }
}

impl SinkHook for MapLogger {
    fn before_insert(&mut self, header: &KeyframeHeader, frame: &FrameView) {
        log_keyframe(&self.recording, header, frame);
    }
    fn after_idle(&mut self, inner: &mut dyn KeyframeSink) {
        if self.last.is_none_or(|t| t.elapsed() >= MAP_EVERY) {
            self.last = Some(Instant::now());
            if let Some((mapper, factor)) = inner.mapper() {
                log_map(&self.recording, mapper, factor);
            }
        }
    }
}

/// Logs `mapper`'s map as splats, and its render at the camera's latest pose (keyframes
/// downsampled by `factor`, so the render is at that size).
pub fn log_map(recording: &Recording, mapper: &mut vantage_recon::mapper::Mapper, factor: u32) {
    let latest = recording.latest.lock().map(|l| *l).unwrap_or_default();
    let rec = &recording.rec;
    rec.set_time_sequence(paths::TICK, latest.tick as i64);
    let _ = rec.log(paths::MAP, &splats(&mapper.gaussians));
    if let Some((pose, k, w, h)) = latest.view {
        let camera = camera_of(&pose, &k, w, h, factor.max(1));
        let r = mapper.render(&camera);
        let rgb = rgb_to_u8(&r.colour);
        let _ = rec.log(
            paths::MAP_RENDER,
            &rerun::Image::from_rgb24(rgb, [r.width, r.height]),
        );
    }
}

/// A keyframe as a marked camera with a thumbnail, at [`paths::KEYFRAMES`]`/NNNN`.
fn log_keyframe(recording: &Recording, header: &KeyframeHeader, frame: &FrameView) {
    use crate::ticks::{thumbnail, THUMBNAIL};
    let h = &header.frame;
    let tick = recording.latest.lock().map(|l| l.tick).unwrap_or_default();
    let (thumb, tw, th) = thumbnail(frame.rgb, h.width, h.height, THUMBNAIL);
    let f = THUMBNAIL as f32;
    let mut k = h.intrinsics;
    k.fx /= f;
    k.fy /= f;
    k.cx = (k.cx + 0.5) / f - 0.5;
    k.cy = (k.cy + 0.5) / f - 0.5;
    recording.camera(
        paths::TICK,
        tick as i64,
        &format!("{}/{:04}", paths::KEYFRAMES, header.keyframe_index),
        &h.world_from_camera,
        &k,
        &thumb,
        (tw, th),
    );
}

/// Gaussians as Rerun splats: linear scales, the DC colour as the renderer uses it
/// (0.5 + C0·dc) and the opacity as alpha.
pub fn splats(g: &vantage_recon::gaussians::Gaussians) -> rerun::GaussianSplats3D {
    let colours: Vec<rerun::Color> = (0..g.len())
        .map(|i| {
            let c = (g.sh_dc[i] * vantage_recon::sh::SH_C0 + 0.5)
                .clamp(glam::Vec3::ZERO, glam::Vec3::ONE)
                * 255.0;
            let a = sigmoid(g.opacity_logits[i]).clamp(0.0, 1.0) * 255.0;
            rerun::Color::from_unmultiplied_rgba(c.x as u8, c.y as u8, c.z as u8, a as u8)
        })
        .collect();
    rerun::GaussianSplats3D::new(g.means.iter().map(|m| m.to_array()))
        .with_scales(g.log_scales.iter().map(|s| s.exp().to_array()))
        .with_quaternions(g.rotations.iter().map(|q| rerun::Quaternion::from_xyzw(*q)))
        .with_colors(colours)
}
