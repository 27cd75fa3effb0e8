//! `novelty`, the study's baseline: `0.5 · pose novelty + 0.5 · image novelty`.
//!
//! - Pose novelty is 1 when the camera centre is at least `radius_m` from every *place* of
//!   the episode so far, and the centre then becomes a place. Places are stored only when
//!   novel: storing every position (as the first version did) put each new position within
//!   one 0.25 m step of the last one, so with a 0.5 m radius the term never fired after the
//!   first frame. The study gives no radius. 0.45 m makes every second forward step into
//!   new space novel (two steps, 0.5 m, clear it with room for rounding and sliding along a
//!   wall), while standing still, spinning, dithering and walking back over the path are
//!   not.
//! - Image novelty is 1 when the SSIM of the grey frame (area-averaged to 32×32) against
//!   every stored earlier frame is at most `ssim_threshold` (0.95).
//! - The first frame of an episode is stored and scores 0: it answers no action.
//!
//! Bounded: thumbnails and places live in fixed-capacity rings allocated up front
//! (`capacity` thumbnails, default 256; 16× as many places). When a ring is full the
//! oldest entry is overwritten, so a view or place older than the ring counts as new again
//! — at 10 Hz the default thumbnail ring remembers the last 25.6 s.

use super::{RewardError, Score, Scorer};
use serde::{Deserialize, Serialize};
use vantage_recon::metrics::ssim_grey;
use vantage_sim_bridge::wire::{FrameView, PoseQuality};

/// Side of the stored grey thumbnails, pixels.
pub const THUMB: usize = 32;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoveltyConfig {
    /// A position this far from every place of the episode is new (and becomes a place),
    /// metres.
    pub radius_m: f32,
    /// A frame whose SSIM against every stored one is at most this is new.
    pub ssim_threshold: f32,
    /// Thumbnails kept (places: 16× as many).
    pub capacity: usize,
}

impl Default for NoveltyConfig {
    fn default() -> Self {
        NoveltyConfig {
            radius_m: 0.45,
            ssim_threshold: 0.95,
            capacity: 256,
        }
    }
}

pub struct NoveltyScorer {
    pub config: NoveltyConfig,
    thumbs: Vec<u8>,
    thumb_count: usize,
    thumb_next: usize,
    positions: Vec<[f32; 3]>,
    position_count: usize,
    position_next: usize,
    current: [u8; THUMB * THUMB],
}

impl NoveltyScorer {
    pub fn new(config: NoveltyConfig) -> Self {
        let capacity = config.capacity.max(1);
        NoveltyScorer {
            config,
            thumbs: vec![0; capacity * THUMB * THUMB],
            thumb_count: 0,
            thumb_next: 0,
            positions: vec![[0.0; 3]; capacity * 16],
            position_count: 0,
            position_next: 0,
            current: [0; THUMB * THUMB],
        }
    }

    /// Pose novelty of a camera centre against the places stored so far.
    pub fn pose_novelty(&self, p: [f32; 3]) -> f32 {
        let r2 = self.config.radius_m * self.config.radius_m;
        let near = self.positions[..self.position_count]
            .iter()
            .any(|q| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2) < r2);
        (!near) as u8 as f32
    }

    fn remember_place(&mut self, p: [f32; 3]) {
        self.positions[self.position_next] = p;
        self.position_next = (self.position_next + 1) % self.positions.len();
        self.position_count = (self.position_count + 1).min(self.positions.len());
    }

    /// Image novelty of the thumbnail in `self.current` (before it is stored).
    fn image_novelty(&self) -> f32 {
        let n = THUMB * THUMB;
        let similar = (0..self.thumb_count).any(|i| {
            ssim_grey(
                &self.current,
                &self.thumbs[i * n..(i + 1) * n],
                THUMB,
                THUMB,
            ) > self.config.ssim_threshold
        });
        (!similar) as u8 as f32
    }

    fn remember_thumb(&mut self) {
        let n = THUMB * THUMB;
        let i = self.thumb_next;
        self.thumbs[i * n..(i + 1) * n].copy_from_slice(&self.current);
        self.thumb_next = (i + 1) % (self.thumbs.len() / n);
        self.thumb_count = (self.thumb_count + 1).min(self.thumbs.len() / n);
    }
}

/// Area-averaged grey (BT.601 weights) thumbnail of an RGB8 image.
pub fn grey_thumbnail(rgb: &[u8], width: usize, height: usize, out: &mut [u8; THUMB * THUMB]) {
    for ty in 0..THUMB {
        let (y0, y1) = vantage_policy::obs::box_bin(ty, THUMB, height);
        for tx in 0..THUMB {
            let (x0, x1) = vantage_policy::obs::box_bin(tx, THUMB, width);
            let (mut sum, mut count) = (0u32, 0u32);
            for y in y0..y1 {
                for x in x0..x1 {
                    let p = &rgb[(y * width + x) * 3..(y * width + x) * 3 + 3];
                    sum += 299 * p[0] as u32 + 587 * p[1] as u32 + 114 * p[2] as u32;
                    count += 1;
                }
            }
            out[ty * THUMB + tx] = (sum / (1000 * count.max(1))) as u8;
        }
    }
}

impl Scorer for NoveltyScorer {
    fn name(&self) -> &'static str {
        "novelty"
    }

    fn reset(&mut self) {
        self.thumb_count = 0;
        self.thumb_next = 0;
        self.position_count = 0;
        self.position_next = 0;
    }

    fn score(&mut self, frame: &FrameView) -> Result<Score, RewardError> {
        let (w, h) = (frame.header.width as usize, frame.header.height as usize);
        let first = self.thumb_count == 0 && self.position_count == 0;
        grey_thumbnail(frame.rgb, w, h, &mut self.current);
        let image = self.image_novelty();
        self.remember_thumb();
        let pose = if frame.pose_quality() == PoseQuality::Invalid {
            0.0
        } else {
            let p = frame.header.world_from_camera.translation_m;
            let novelty = self.pose_novelty(p);
            if novelty > 0.0 {
                self.remember_place(p);
            }
            novelty
        };
        Ok(Score {
            reward: if first { 0.0 } else { 0.5 * pose + 0.5 * image },
            keyframe: false,
            keypoints: 0,
            inliers: 0,
        })
    }
}
