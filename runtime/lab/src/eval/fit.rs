//! Fitting the 3DGS mapper to a capture under a budget fixed per control step, and scoring
//! its renders against ground truth.
//!
//! The onboard mapper runs at a rate beside the loop, so the evaluation gives every agent
//! the same `iterations_per_step` after each control step (once it has a keyframe) and the
//! same `final_iterations` at the end: a longer capture earns more iterations, and an agent
//! that takes more keyframes is not left fewer per keyframe by a fixed total. The
//! ground-truth condition runs this in lock-step with the capture; the COLMAP condition
//! replays the registered keyframes, at their steps, through the same code.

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
    /// Optimisation steps after each control step, once the map has a keyframe.
    pub iterations_per_step: u32,
    /// Uniform refinement over every keyframe after the capture.
    pub final_iterations: u32,
    /// Gaussians the map may hold.
    pub capacity: usize,
    /// Besides the loop's keyframes, every this many-th frame goes into the map (0: the
    /// keyframes alone).
    pub frames_every: u32,
}

impl Default for MapBudget {
    fn default() -> Self {
        MapBudget {
            // every frame, 3DGS's own protocol (docs/design.md, "The map's input")
            frames_every: 1,
            downsample: 2,
            iterations_per_step: 2,
            final_iterations: 300,
            capacity: 40_000,
        }
    }
}

/// PSNR is capped here: a perfect render would otherwise average to infinity.
pub const PSNR_CAP_DB: f32 = 60.0;

/// Views a map is scored at: poses, the simulator's ground truth at the map's size and,
/// for scene views, which of their pixels a keyframe saw.
#[derive(Debug, Clone)]
pub struct Views {
    pub poses: Vec<Pose>,
    pub truth: Vec<Vec<u8>>,
    /// Per view, the map-size pixels whose surface a mapped keyframe saw (None: not
    /// computed, every pixel counts as observed).
    pub observed: Option<Vec<Vec<bool>>>,
    pub intrinsics: Intrinsics,
    /// The simulator's frame size (before downsampling).
    pub frame_size: (u32, u32),
    pub downsample: u32,
}

impl Views {
    pub fn map_size(&self) -> (u32, u32) {
        let f = self.downsample.max(1);
        (self.frame_size.0 / f, self.frame_size.1 / f)
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// What a map with no Gaussians scores here: every view rendered as the mapper's
    /// black background. A map's score means something only by its margin over this.
    pub fn empty_map_scores(&self) -> ViewScores {
        let empty: Vec<Vec<u8>> = self.truth.iter().map(|t| vec![0; t.len()]).collect();
        ViewScores::of(&empty, self)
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

/// One view's scores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ViewScore {
    /// PSNR over all pixels, capped at [`PSNR_CAP_DB`].
    pub psnr_db: f32,
    /// SSIM on luma over the whole view.
    pub ssim: f32,
    /// Share of the view's pixels a mapped keyframe saw (1 where observation is not
    /// computed).
    pub observed_fraction: f32,
    /// PSNR over the observed pixels only (None: no pixel observed).
    pub observed_psnr_db: Option<f32>,
}

/// Scores of a map at a set of views: means over views, and each view's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewScores {
    /// Mean over views of each view's PSNR.
    pub psnr_db: f32,
    /// Mean over views of each view's SSIM.
    pub ssim: f32,
    /// Mean over views of the observed share of pixels.
    pub observed_fraction: f32,
    /// Mean over the views with any observed pixel of their observed-pixel PSNR (None:
    /// no view had one).
    pub observed_psnr_db: Option<f32>,
    pub per_view: Vec<ViewScore>,
}

/// PSNR (dB, capped) of RGB8 `a` against `b` over the pixels where `mask` holds (all
/// pixels without a mask); None when no pixel is included.
pub fn masked_psnr(a: &[u8], b: &[u8], mask: Option<&[bool]>) -> Option<f32> {
    let (mut se, mut n) = (0.0f64, 0usize);
    for (i, (pa, pb)) in a.chunks_exact(3).zip(b.chunks_exact(3)).enumerate() {
        if mask.is_none_or(|m| m[i]) {
            for c in 0..3 {
                let d = pa[c] as f64 - pb[c] as f64;
                se += d * d;
            }
            n += 3;
        }
    }
    if n == 0 {
        return None;
    }
    let mse = se / n as f64;
    Some(if mse == 0.0 {
        PSNR_CAP_DB
    } else {
        ((10.0 * (255.0 * 255.0 / mse).log10()) as f32).min(PSNR_CAP_DB)
    })
}

impl ViewScores {
    pub fn of(renders: &[Vec<u8>], views: &Views) -> Self {
        let (w, h) = views.map_size();
        let per_view: Vec<ViewScore> = renders
            .iter()
            .zip(&views.truth)
            .enumerate()
            .map(|(i, (r, t))| {
                let mask = views.observed.as_ref().map(|m| m[i].as_slice());
                ViewScore {
                    psnr_db: psnr_u8(r, t).min(PSNR_CAP_DB),
                    ssim: ssim_grey(&grey(r), &grey(t), w as usize, h as usize),
                    observed_fraction: mask.map_or(1.0, |m| {
                        m.iter().filter(|&&o| o).count() as f32 / m.len().max(1) as f32
                    }),
                    observed_psnr_db: masked_psnr(r, t, mask),
                }
            })
            .collect();
        let mean = |v: &mut dyn Iterator<Item = f32>| {
            let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
            (n > 0).then(|| s / n as f32)
        };
        ViewScores {
            psnr_db: mean(&mut per_view.iter().map(|v| v.psnr_db)).unwrap_or(0.0),
            ssim: mean(&mut per_view.iter().map(|v| v.ssim)).unwrap_or(0.0),
            observed_fraction: mean(&mut per_view.iter().map(|v| v.observed_fraction))
                .unwrap_or(0.0),
            observed_psnr_db: mean(&mut per_view.iter().filter_map(|v| v.observed_psnr_db)),
            per_view,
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
                // an evaluation's map keeps every frame it is given (a deploy run's mapper
                // forgets old ones to bound its memory)
                max_keyframes: usize::MAX,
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

    /// Inserts a keyframe seen from `world_from_camera` (ground truth or an estimate).
    pub fn add(&mut self, frame: &FrameView, world_from_camera: &Pose) {
        let f = self.budget.downsample.max(1);
        insert_frame(&mut self.mapper, frame, world_from_camera, f);
    }

    /// One control step's share: recent keyframes favoured, as the onboard mapper does
    /// (nothing before the first keyframe).
    pub fn step(&mut self) {
        let n = self.budget.iterations_per_step;
        if n > 0 && !self.mapper.keyframes.is_empty() {
            self.mapper.iterate(n);
            self.used += n;
        }
    }

    /// The final refinement, uniform over the keyframes (nothing without keyframes: an
    /// empty map).
    pub fn finish(&mut self) {
        let n = self.budget.final_iterations;
        if n > 0 && !self.mapper.keyframes.is_empty() {
            self.mapper.refine(n);
            self.used += n;
        }
    }

    /// Renders the map at the views' poses (RGB8 at the map's size).
    pub fn render(&mut self, views: &Views) -> Vec<Vec<u8>> {
        let (w, h) = views.frame_size;
        views
            .poses
            .iter()
            .map(|p| {
                let camera = camera_of(p, &views.intrinsics, w, h, views.downsample);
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

    pub fn score(&mut self, views: &Views) -> (ViewScores, Vec<Vec<u8>>) {
        let renders = self.render(views);
        (ViewScores::of(&renders, views), renders)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn views(truth: Vec<Vec<u8>>, observed: Option<Vec<Vec<bool>>>, side: u32) -> Views {
        Views {
            poses: vec![Pose::IDENTITY; truth.len()],
            truth,
            observed,
            intrinsics: Intrinsics::from_hfov(side, side, 1.0),
            frame_size: (side, side),
            downsample: 1,
        }
    }

    #[test]
    fn a_map_that_is_the_truth_scores_the_cap() {
        let truth: Vec<u8> = (0..16 * 16 * 3).map(|i| (i * 7 % 251) as u8).collect();
        let v = views(vec![truth.clone()], None, 16);
        let s = ViewScores::of(&[truth], &v);
        assert_eq!(s.psnr_db, PSNR_CAP_DB);
        assert!((s.ssim - 1.0).abs() < 1e-6);
        assert_eq!(s.observed_fraction, 1.0, "no mask: every pixel counts");
        assert_eq!(s.observed_psnr_db, Some(PSNR_CAP_DB));
        let off = vec![110u8; 16 * 16 * 3];
        let d = ViewScores::of(&[vec![100u8; 16 * 16 * 3]], &views(vec![off], None, 16));
        // MSE 100: 10·log10(255²/100) = 28.13 dB
        assert!((d.psnr_db - 28.13).abs() < 0.01, "{}", d.psnr_db);
    }

    #[test]
    fn an_empty_map_scores_the_black_background() {
        // two views of flat grey 51 and 255: MSE 51² and 255², so 20·log10(255/51) = 13.98 dB
        // and 0 dB
        let v = views(vec![vec![51u8; 8 * 8 * 3], vec![255u8; 8 * 8 * 3]], None, 8);
        let e = v.empty_map_scores();
        assert!((e.per_view[0].psnr_db - 13.98).abs() < 0.01, "{e:?}");
        assert!(e.per_view[1].psnr_db.abs() < 0.01, "{e:?}");
        assert!((e.psnr_db - 6.99).abs() < 0.01, "{e:?}");
    }

    #[test]
    fn a_half_observed_view_reports_half_and_scores_only_its_observed_pixels() {
        // the left half rendered right, the right half wrong and unobserved
        let (w, h) = (16usize, 16usize);
        let truth = vec![120u8; w * h * 3];
        let mut render = truth.clone();
        let mut mask = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                if x < w / 2 {
                    mask[y * w + x] = true;
                } else {
                    render[(y * w + x) * 3..(y * w + x) * 3 + 3].fill(0);
                }
            }
        }
        let v = views(vec![truth], Some(vec![mask]), 16);
        let s = ViewScores::of(&[render], &v);
        assert!((s.observed_fraction - 0.5).abs() < 1e-6, "{s:?}");
        assert_eq!(s.observed_psnr_db, Some(PSNR_CAP_DB), "{s:?}");
        assert!(s.psnr_db < 15.0, "all pixels count the wrong half: {s:?}");
        let none = views(vec![vec![9u8; 12]], Some(vec![vec![false; 4]]), 2);
        let n = ViewScores::of(&[vec![9u8; 12]], &none);
        assert_eq!(n.observed_fraction, 0.0);
        assert_eq!(
            n.observed_psnr_db, None,
            "nothing observed: no observed PSNR"
        );
    }

    #[test]
    fn the_budget_is_per_step_plus_the_final_refinement() {
        let budget = MapBudget {
            downsample: 1,
            iterations_per_step: 3,
            final_iterations: 7,
            capacity: 2_000,
            frames_every: 0,
        };
        let mut fit = MapFit::new(budget, 0);
        fit.step();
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
        fit.add(&frame, &Pose::IDENTITY);
        for _ in 0..4 {
            fit.step();
        }
        fit.finish();
        assert_eq!(fit.iterations_used(), 4 * 3 + 7);
        assert_eq!(fit.mapper.stats.iterations, 19);
    }
}
