//! `surface`, ours and dense: the share of the frame's depth samples that land on surface no
//! earlier frame of the episode saw. Depth is back-projected (every `pixel_stride`-th pixel in
//! x and y, within `max_range_m`) into voxels of `voxel_m`; the reward is the samples whose
//! voxel was new, over the samples taken. It is what evaluation's completion score counts
//! (the share of the surface seen within 3 m), one frame at a time, so a policy trained on it
//! is paid for what the map will be scored on — turning to face an unseen wall pays, as
//! does walking into a new room; standing still, and looking again at what was seen, do
//! not.
//!
//! The voxels are [`SeenVoxels`], which the learned agent's "seen" channel reads too.
//! Bounded: the voxels are one bit each in a fixed box around the episode's first pose
//! (`half_extent_m` either side in x and z, `height_m` up from 2 m below the camera: the floor
//! of a camera 1.5 m up is inside), allocated
//! once; a sample outside the box is counted as taken but never new. No allocation per
//! frame.

use super::{RewardError, Score, Scorer};
use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};
use vantage_sim_bridge::wire::{FrameView, PoseQuality};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SurfaceConfig {
    /// Voxel edge, metres.
    pub voxel_m: f32,
    /// Depth beyond this is not counted as seen (evaluation's completion limit), metres.
    pub max_range_m: f32,
    /// Every n-th pixel in x and y is back-projected.
    pub pixel_stride: u32,
    /// The voxel box spans this far either side of the episode's first pose, metres.
    pub half_extent_m: f32,
    /// …and this high, from 2 m below the first camera centre, metres.
    pub height_m: f32,
}

impl Default for SurfaceConfig {
    fn default() -> Self {
        SurfaceConfig {
            voxel_m: 0.1,
            max_range_m: 3.0,
            pixel_stride: 4,
            half_extent_m: 16.0,
            height_m: 4.5,
        }
    }
}

impl SurfaceConfig {
    pub fn validate(&self) -> Result<(), String> {
        let ok = |v: f32| v.is_finite() && v > 0.0;
        if !(ok(self.voxel_m)
            && ok(self.max_range_m)
            && ok(self.half_extent_m)
            && ok(self.height_m))
        {
            return Err(
                "reward.surface: voxel_m, max_range_m, half_extent_m and height_m must be > 0"
                    .into(),
            );
        }
        if self.pixel_stride == 0 {
            return Err("reward.surface.pixel_stride must be ≥ 1".into());
        }
        // checked: extents from a config file can be anything
        let cells = self
            .dims()
            .iter()
            .try_fold(1u64, |n, &d| n.checked_mul(d as u64))
            .unwrap_or(u64::MAX);
        if cells > 1 << 30 {
            return Err(format!(
                "reward.surface: the voxel box has {cells} voxels (at most 2^30): raise voxel_m \
                 or shrink half_extent_m / height_m"
            ));
        }
        Ok(())
    }

    /// Voxels along x, y, z.
    fn dims(&self) -> [usize; 3] {
        let across = (2.0 * self.half_extent_m / self.voxel_m).ceil() as usize;
        let up = (self.height_m / self.voxel_m).ceil() as usize;
        [across.max(1), up.max(1), across.max(1)]
    }
}

/// The surface an episode has seen: one bit per voxel in a fixed box around the episode's
/// first posed frame, allocated once. The `surface` reward and the learned agent's "seen"
/// observation channel both read depth through it.
pub struct SeenVoxels {
    pub config: SurfaceConfig,
    dims: [usize; 3],
    bits: Vec<u64>,
    /// World position of voxel (0, 0, 0)'s corner; set by an episode's first posed frame.
    origin: Option<Vec3>,
    /// Voxels seen this episode.
    pub seen: u64,
}

/// What [`SeenVoxels::observe`] and [`SeenVoxels::query`] call per pixel sampled: `(u, v,
/// seen)`, `seen` `None` where the pixel has no usable depth.
pub trait OnSample: FnMut(usize, usize, Option<bool>) {}
impl<F: FnMut(usize, usize, Option<bool>)> OnSample for F {}

impl SeenVoxels {
    /// `config` must have passed [`SurfaceConfig::validate`].
    pub fn new(config: SurfaceConfig) -> Self {
        let dims = config.dims();
        let n = dims[0] * dims[1] * dims[2];
        SeenVoxels {
            config,
            dims,
            bits: vec![0; n.div_ceil(64)],
            origin: None,
            seen: 0,
        }
    }

    /// Forgets the episode.
    pub fn clear(&mut self) {
        self.bits.fill(0);
        self.origin = None;
        self.seen = 0;
    }

    /// Whether the voxel holding `p` was seen (`None` outside the box), marking it when
    /// `mark`.
    fn visit(&mut self, origin: Vec3, p: Vec3, mark: bool) -> Option<bool> {
        let v = (p - origin) / self.config.voxel_m;
        if v.x < 0.0 || v.y < 0.0 || v.z < 0.0 {
            return None;
        }
        let (x, y, z) = (v.x as usize, v.y as usize, v.z as usize);
        let [dx, dy, dz] = self.dims;
        if x >= dx || y >= dy || z >= dz {
            return None;
        }
        let i = (z * dy + y) * dx + x;
        let (word, bit) = (i / 64, 1u64 << (i % 64));
        let before = self.bits[word] & bit != 0;
        if mark {
            self.bits[word] |= bit;
            self.seen += !before as u64;
        }
        Some(before)
    }

    /// Back-projects every `stride`-th pixel of `frame` in x and y and marks its voxel,
    /// calling `f(u, v, seen)` per pixel sampled: `Some(seen before)` for depth within
    /// range inside the box, `None` otherwise (no depth, too far, outside). Marking as it
    /// goes, a second sample in a voxel the frame already hit reads as seen. A frame
    /// without depth or pose samples nothing and returns false.
    pub fn observe(&mut self, frame: &FrameView, stride: usize, f: impl OnSample) -> bool {
        self.walk(frame, stride, true, f)
    }

    /// [`SeenVoxels::observe`] without marking: what earlier frames saw of this one.
    pub fn query(&mut self, frame: &FrameView, stride: usize, f: impl OnSample) -> bool {
        self.walk(frame, stride, false, f)
    }

    fn walk(&mut self, frame: &FrameView, stride: usize, mark: bool, mut f: impl OnSample) -> bool {
        let h = frame.header;
        let (Some(depth), true) = (frame.depth_mm, frame.pose_quality() != PoseQuality::Invalid)
        else {
            return false;
        };
        let pose = h.world_from_camera;
        let rotation = Quat::from_array(pose.rotation_xyzw);
        let t = Vec3::from_array(pose.translation_m);
        let c = self.config;
        let origin = *self.origin.get_or_insert(Vec3::new(
            t.x - c.half_extent_m,
            t.y - 2.0,
            t.z - c.half_extent_m,
        ));
        let k = h.intrinsics;
        let (w, ht) = (h.width as usize, h.height as usize);
        let stride = stride.max(1);
        for v in (stride / 2..ht).step_by(stride) {
            for u in (stride / 2..w).step_by(stride) {
                let mm = depth[v * w + u];
                let d = mm as f32 / 1000.0;
                let p = Vec3::new(
                    (u as f32 - k.cx) / k.fx * d,
                    (v as f32 - k.cy) / k.fy * d,
                    d,
                );
                let seen = if mm == 0 || p.length() > c.max_range_m {
                    None
                } else {
                    self.visit(origin, t + rotation * p, mark)
                };
                f(u, v, seen);
            }
        }
        true
    }
}

pub struct SurfaceScorer {
    voxels: SeenVoxels,
}

impl SurfaceScorer {
    /// `config` must have passed [`SurfaceConfig::validate`].
    pub fn new(config: SurfaceConfig) -> Self {
        SurfaceScorer {
            voxels: SeenVoxels::new(config),
        }
    }

    /// Voxels seen this episode.
    pub fn seen(&self) -> u64 {
        self.voxels.seen
    }
}

impl Scorer for SurfaceScorer {
    fn name(&self) -> &'static str {
        "surface"
    }

    fn reset(&mut self) {
        self.voxels.clear();
    }

    fn score(&mut self, frame: &FrameView) -> Result<Score, RewardError> {
        let (mut taken, mut new) = (0u32, 0u32);
        let stride = self.voxels.config.pixel_stride as usize;
        self.voxels.observe(frame, stride, |_, _, seen| {
            taken += 1;
            new += (seen == Some(false)) as u32;
        });
        Ok(Score {
            reward: if taken == 0 {
                0.0
            } else {
                new as f32 / taken as f32
            },
            ..Score::default()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vantage_sim_bridge::wire::{frame_layout, ClockDomain, FrameHeader, Intrinsics, Pose};

    /// A 16×16 frame at `x` on the x axis, the identity rotation (looking along +z), at a
    /// wall `d_mm` away.
    fn frame(x: f32, d_mm: u16) -> (FrameHeader, Vec<u8>) {
        let (w, h) = (16u32, 16u32);
        let (len, depth_offset) = frame_layout(w, h, true);
        let mut payload = vec![0u8; len];
        for px in payload[depth_offset as usize..].chunks_exact_mut(2) {
            px.copy_from_slice(&d_mm.to_le_bytes());
        }
        let header = FrameHeader {
            clock_domain: ClockDomain::Virtual as u32,
            sequence: 1,
            episode_id: 1,
            ..FrameHeader::rgbd(
                w,
                h,
                Intrinsics::from_hfov(w, h, 90f32.to_radians()),
                Pose {
                    translation_m: [x, 1.5, 0.0],
                    rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
                },
            )
        };
        (header, payload)
    }

    fn score(s: &mut SurfaceScorer, x: f32, d_mm: u16) -> f32 {
        let (h, p) = frame(x, d_mm);
        s.score(&FrameView::new(&h, &p).unwrap()).unwrap().reward
    }

    #[test]
    fn a_voxel_box_too_big_to_count_is_refused_not_an_overflow() {
        // tests/tests/fuzz.rs: a product of dimensions that overflows u64 panicked
        let huge = SurfaceConfig {
            voxel_m: 1e-6,
            half_extent_m: 1e9,
            height_m: 1e9,
            ..SurfaceConfig::default()
        };
        assert!(huge.validate().unwrap_err().contains("voxels"));
        assert!(SurfaceConfig::default().validate().is_ok());
    }

    #[test]
    fn new_surface_pays_and_seen_or_far_surface_does_not() {
        let mut s = SurfaceScorer::new(SurfaceConfig::default());
        // a wall 1.5 m away, 90° view: 3 m across, sampled every 4 px of 16 → 4 × 4 samples
        // 0.75 m apart, each on its own 10 cm voxel
        assert_eq!(score(&mut s, 0.0, 1500), 1.0);
        assert_eq!(s.seen(), 16);
        assert_eq!(score(&mut s, 0.0, 1500), 0.0, "the same view again");
        assert_eq!(score(&mut s, 0.75, 1500), 0.25, "one column of four is new");
        assert_eq!(score(&mut s, 10.0, 4000), 0.0, "beyond 3 m is not seen");
        s.reset();
        assert_eq!(score(&mut s, 0.0, 1500), 1.0, "a new episode forgets");
        assert_eq!(
            score(&mut s, 40.0, 1000),
            0.0,
            "outside the box counts nothing"
        );
    }

    #[test]
    fn a_box_too_large_is_refused_by_name() {
        let c = SurfaceConfig {
            voxel_m: 0.001,
            ..SurfaceConfig::default()
        };
        assert!(c.validate().unwrap_err().contains("voxel_m"));
        assert!(SurfaceConfig::default().validate().is_ok());
    }
}
