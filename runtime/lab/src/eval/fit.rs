//! Fitting the 3DGS mapper to a capture under a fixed iteration budget, and scoring its
//! renders against ground truth at held-out poses.
//!
//! Every agent's map gets the same number of optimisation steps, whatever its keyframe
//! count: `iterations_per_keyframe` after each keyframe (while the budget lasts), the rest
//! after the last one. The ground-truth condition runs this in lock-step with the capture;
//! the COLMAP condition replays the registered keyframes through the same code.

use serde::{Deserialize, Serialize};
use vantage_recon::mapper::{rgb_to_u8, Mapper, MapperConfig};
use vantage_recon::metrics::{psnr_u8, ssim_grey};
use vantage_runtime::keyframes::splat::{camera_of, downsample, insert_frame};
use vantage_sim_bridge::wire::{FrameHeader, FrameView, Intrinsics, Pose};

/// The mapper's budget, the same for every agent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapBudget {
    /// Keyframes are box-downsampled by this factor; the map is scored at that size.
    pub downsample: u32,
    /// Optimisation steps in all.
    pub iterations: u32,
    /// Steps after each keyframe, while the budget lasts.
    pub iterations_per_keyframe: u32,
    /// Gaussians the map may hold.
    pub capacity: usize,
}

impl Default for MapBudget {
    fn default() -> Self {
        MapBudget {
            downsample: 4,
            iterations: 1000,
            iterations_per_keyframe: 10,
            capacity: 20_000,
        }
    }
}

/// PSNR is capped here: a perfect render would otherwise average to infinity.
pub const PSNR_CAP_DB: f32 = 60.0;

/// Held-out views: poses and the simulator's ground truth at the map's size.
pub struct HeldOut {
    pub poses: Vec<Pose>,
    pub truth: Vec<Vec<u8>>,
    pub intrinsics: Intrinsics,
    /// The simulator's frame size (before downsampling).
    pub frame_size: (u32, u32),
    pub downsample: u32,
}

impl HeldOut {
    pub fn map_size(&self) -> (u32, u32) {
        let f = self.downsample.max(1);
        (self.frame_size.0 / f, self.frame_size.1 / f)
    }

    /// What a map with no Gaussians scores here: every view rendered as the mapper's
    /// black background. A map's score means something only by its margin over this.
    pub fn empty_map_scores(&self) -> ViewScores {
        let (w, h) = self.map_size();
        let empty: Vec<Vec<u8>> = self.truth.iter().map(|t| vec![0; t.len()]).collect();
        ViewScores::of(&empty, &self.truth, w, h)
    }
}

/// Box-downsamples an RGB8 image by `factor`.
pub fn downsample_rgb(rgb: &[u8], width: u32, height: u32, factor: u32) -> Vec<u8> {
    let header = FrameHeader {
        width,
        height,
        ..FrameHeader::default()
    };
    let view = FrameView {
        header: &header,
        rgb,
        depth_mm: None,
    };
    downsample(&view, factor).0
}

/// Rec. 601 luma of RGB8.
pub fn grey(rgb: &[u8]) -> Vec<u8> {
    rgb.chunks_exact(3)
        .map(|p| (0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32).round() as u8)
        .collect()
}

/// Scores of a map at the held-out views.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewScores {
    /// Mean over views of each view's PSNR (capped at [`PSNR_CAP_DB`]).
    pub psnr_db: f32,
    /// Mean over views of each view's SSIM (on luma).
    pub ssim: f32,
    pub psnr_per_view_db: Vec<f32>,
    pub ssim_per_view: Vec<f32>,
}

impl ViewScores {
    pub fn of(renders: &[Vec<u8>], truth: &[Vec<u8>], width: u32, height: u32) -> Self {
        let psnr: Vec<f32> = renders
            .iter()
            .zip(truth)
            .map(|(r, t)| psnr_u8(r, t).min(PSNR_CAP_DB))
            .collect();
        let ssim: Vec<f32> = renders
            .iter()
            .zip(truth)
            .map(|(r, t)| ssim_grey(&grey(r), &grey(t), width as usize, height as usize))
            .collect();
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len().max(1) as f32;
        ViewScores {
            psnr_db: mean(&psnr),
            ssim: mean(&ssim),
            psnr_per_view_db: psnr,
            ssim_per_view: ssim,
        }
    }
}

/// A map being fitted under a [`MapBudget`].
pub struct MapFit {
    pub mapper: Mapper,
    pub budget: MapBudget,
    used: u32,
}

impl MapFit {
    pub fn new(budget: MapBudget, seed: u64) -> Self {
        MapFit {
            mapper: Mapper::new(MapperConfig {
                capacity: budget.capacity,
                iterations_per_keyframe: budget.iterations_per_keyframe,
                seed,
                ..MapperConfig::default()
            }),
            budget,
            used: 0,
        }
    }

    pub fn iterations_used(&self) -> u32 {
        self.used
    }

    /// Up to `n` of the budget's iterations: favouring the recent keyframes while mapping,
    /// drawing them uniformly in the final refinement.
    fn iterate(&mut self, n: u32, uniform: bool) {
        let n = n.min(self.budget.iterations - self.used);
        if n > 0 && !self.mapper.keyframes.is_empty() {
            if uniform {
                self.mapper.refine(n);
            } else {
                self.mapper.iterate(n);
            }
            self.used += n;
        }
    }

    /// Inserts a keyframe seen from `world_from_camera` (ground truth or an estimate) and
    /// optimises for this keyframe's share of the budget.
    pub fn add(&mut self, frame: &FrameView, world_from_camera: &Pose) {
        let f = self.budget.downsample.max(1);
        insert_frame(&mut self.mapper, frame, world_from_camera, f);
        self.iterate(self.budget.iterations_per_keyframe, false);
    }

    /// Spends what is left of the budget (nothing without keyframes: an empty map).
    pub fn finish(&mut self) {
        self.iterate(u32::MAX, true);
    }

    /// Renders the map at the held-out poses (RGB8 at the map's size).
    pub fn render(&mut self, held_out: &HeldOut) -> Vec<Vec<u8>> {
        let (w, h) = held_out.frame_size;
        held_out
            .poses
            .iter()
            .map(|p| {
                let camera = camera_of(p, &held_out.intrinsics, w, h, held_out.downsample);
                rgb_to_u8(&self.mapper.render(&camera).colour)
            })
            .collect()
    }

    /// Mean PSNR of the map at `count` evenly spaced keyframes against their own images.
    pub fn keyframe_views_psnr_db(&mut self, count: usize) -> f32 {
        let n = self.mapper.keyframes.len();
        if n == 0 || count == 0 {
            return 0.0;
        }
        let picks: Vec<usize> = (0..count.min(n)).map(|i| i * n / count.min(n)).collect();
        let mut total = 0.0;
        for &i in &picks {
            let kf = &self.mapper.keyframes[i];
            let (camera, truth) = (kf.camera, rgb_to_u8(&kf.rgb));
            let render = rgb_to_u8(&self.mapper.render(&camera).colour);
            total += psnr_u8(&render, &truth).min(PSNR_CAP_DB);
        }
        total / picks.len() as f32
    }

    pub fn score(&mut self, held_out: &HeldOut) -> (ViewScores, Vec<Vec<u8>>) {
        let renders = self.render(held_out);
        let (w, h) = held_out.map_size();
        (ViewScores::of(&renders, &held_out.truth, w, h), renders)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scores_identical_and_different_views() {
        let a = vec![vec![100u8; 16 * 16 * 3]];
        let b = vec![vec![110u8; 16 * 16 * 3]];
        let same = ViewScores::of(&a, &a, 16, 16);
        assert_eq!(same.psnr_db, PSNR_CAP_DB);
        assert!((same.ssim - 1.0).abs() < 1e-6);
        let diff = ViewScores::of(&a, &b, 16, 16);
        // MSE 100: 10·log10(255²/100) = 28.13 dB
        assert!((diff.psnr_db - 28.13).abs() < 0.01, "{}", diff.psnr_db);
    }

    #[test]
    fn an_empty_map_scores_the_black_background() {
        // two views of flat grey 51 and 255: MSE 51² and 255², so 20·log10(255/51) = 13.98 dB
        // and 0 dB
        let held_out = HeldOut {
            poses: vec![Pose::IDENTITY; 2],
            truth: vec![vec![51u8; 8 * 8 * 3], vec![255u8; 8 * 8 * 3]],
            intrinsics: Intrinsics::from_hfov(8, 8, 1.0),
            frame_size: (8, 8),
            downsample: 1,
        };
        let e = held_out.empty_map_scores();
        assert!((e.psnr_per_view_db[0] - 13.98).abs() < 0.01, "{e:?}");
        assert!(e.psnr_per_view_db[1].abs() < 0.01, "{e:?}");
        assert!((e.psnr_db - 6.99).abs() < 0.01, "{e:?}");
    }

    #[test]
    fn the_budget_is_spent_exactly_once() {
        let budget = MapBudget {
            downsample: 1,
            iterations: 25,
            iterations_per_keyframe: 10,
            capacity: 2_000,
        };
        let mut fit = MapFit::new(budget, 0);
        fit.finish();
        assert_eq!(
            fit.iterations_used(),
            0,
            "no keyframes: nothing to optimise"
        );
        let (w, h) = (16u32, 16u32);
        let (len, off) = vantage_sim_bridge::wire::frame_layout(w, h, true);
        let mut payload = vec![128u8; len];
        for i in 0..(w * h) as usize {
            payload[off as usize + 2 * i..off as usize + 2 * i + 2]
                .copy_from_slice(&2000u16.to_ne_bytes());
        }
        let header = FrameHeader {
            width: w,
            height: h,
            depth_format: vantage_sim_bridge::wire::DepthFormat::U16Millimetres as u32,
            depth_offset: off,
            intrinsics: Intrinsics::from_hfov(w, h, 90f32.to_radians()),
            ..FrameHeader::default()
        };
        let frame = FrameView::new(&header, &payload).unwrap();
        for _ in 0..3 {
            fit.add(&frame, &Pose::IDENTITY);
        }
        assert_eq!(fit.iterations_used(), 25, "10 + 10 + the last 5");
        fit.finish();
        assert_eq!(fit.mapper.stats.iterations, 25);
    }
}
