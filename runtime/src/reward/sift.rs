//! SIFT keypoints, ratio-test matching and an essential-matrix RANSAC check (OpenCV), with
//! every buffer kept between calls so the steady state reuses its `Mat`s and vectors.

use opencv::core::{no_array, DMatch, KeyPoint, Mat, Point2f, Vector, CV_64F, CV_8UC3};
use opencv::prelude::*;
use opencv::{calib3d, features2d, imgproc};
use thiserror::Error;
use vantage_sim_bridge::wire::Intrinsics;

#[derive(Debug, Error)]
pub enum SiftError {
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("image buffer has {got} bytes, {width}x{height} RGB8 needs {needed}")]
    Size {
        width: u32,
        height: u32,
        needed: usize,
        got: usize,
    },
}

/// `[reward.sift]`: shared by every SIFT term and by keyframe selection.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SiftConfig {
    /// Frames are resized to this width (height keeps the aspect) before detection; 0 = as is.
    pub working_width: u32,
    /// Keep at most this many keypoints (strongest first); 0 = all.
    pub max_features: i32,
    /// Lowe's ratio test.
    pub ratio: f32,
    /// RANSAC inlier threshold, pixels at the working size.
    pub ransac_threshold_px: f64,
}

impl Default for SiftConfig {
    fn default() -> Self {
        SiftConfig {
            working_width: 128,
            max_features: 500,
            ratio: 0.75,
            ransac_threshold_px: 1.0,
        }
    }
}

/// Keypoints and descriptors of one frame.
#[derive(Debug, Default)]
pub struct Features {
    pub keypoints: Vector<KeyPoint>,
    pub descriptors: Mat,
}

impl Features {
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
}

/// Matches between two frames: after the ratio test, and RANSAC inliers of the essential matrix.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MatchStats {
    pub ratio_matches: usize,
    pub inliers: usize,
}

pub struct SiftEngine {
    pub config: SiftConfig,
    sift: opencv::core::Ptr<features2d::SIFT>,
    matcher: features2d::BFMatcher,
    grey: Mat,
    resized: Mat,
    knn: Vector<Vector<DMatch>>,
    points_a: Vector<Point2f>,
    points_b: Vector<Point2f>,
    inlier_mask: Mat,
    camera: Mat,
}

impl SiftEngine {
    pub fn new(config: SiftConfig) -> Result<Self, SiftError> {
        Ok(SiftEngine {
            config,
            sift: features2d::SIFT::create(config.max_features, 3, 0.04, 10.0, 1.6)?,
            matcher: features2d::BFMatcher::new(opencv::core::NORM_L2, false)?,
            grey: Mat::default(),
            resized: Mat::default(),
            knn: Vector::new(),
            points_a: Vector::new(),
            points_b: Vector::new(),
            inlier_mask: Mat::default(),
            camera: Mat::zeros(3, 3, CV_64F)?.to_mat()?,
        })
    }

    /// Scale from the frame to the working size.
    pub fn scale(&self, width: u32) -> f32 {
        if self.config.working_width == 0 || self.config.working_width >= width {
            1.0
        } else {
            self.config.working_width as f32 / width as f32
        }
    }

    /// Detects on an RGB8 frame that stays where it is (borrowed, not copied: the `Mat` header
    /// points into `rgb`, e.g. into shared memory).
    pub fn detect(
        &mut self,
        rgb: &[u8],
        width: u32,
        height: u32,
        out: &mut Features,
    ) -> Result<usize, SiftError> {
        let needed = width as usize * height as usize * 3;
        if rgb.len() < needed {
            return Err(SiftError::Size {
                width,
                height,
                needed,
                got: rgb.len(),
            });
        }
        // SAFETY: the Mat header borrows `rgb` for this call only and OpenCV only reads it
        // (cvt_color writes into `self.grey`); rows are packed, so step = width * 3.
        let view = unsafe {
            Mat::new_rows_cols_with_data_unsafe(
                height as i32,
                width as i32,
                CV_8UC3,
                rgb.as_ptr() as *mut std::ffi::c_void,
                width as usize * 3,
            )?
        };
        imgproc::cvt_color(&view, &mut self.grey, imgproc::COLOR_RGB2GRAY, 0)?;
        let s = self.scale(width);
        let image = if s < 1.0 {
            let size = opencv::core::Size::new(
                (width as f32 * s).round() as i32,
                (height as f32 * s).round() as i32,
            );
            imgproc::resize(
                &self.grey,
                &mut self.resized,
                size,
                0.0,
                0.0,
                imgproc::INTER_AREA,
            )?;
            &self.resized
        } else {
            &self.grey
        };
        self.sift.detect_and_compute(
            image,
            &no_array(),
            &mut out.keypoints,
            &mut out.descriptors,
            false,
        )?;
        Ok(out.keypoints.len())
    }

    /// Lowe's ratio-test matches from `a` to `b` (the study's `sift_matches` count); fills
    /// the matched points for a geometric check.
    pub fn ratio_matches(&mut self, a: &Features, b: &Features) -> Result<usize, SiftError> {
        self.points_a.clear();
        self.points_b.clear();
        if a.len() < 2 || b.len() < 2 {
            return Ok(0);
        }
        self.knn.clear();
        self.matcher.knn_train_match(
            &a.descriptors,
            &b.descriptors,
            &mut self.knn,
            2,
            &no_array(),
            false,
        )?;
        for pair in self.knn.iter() {
            if pair.len() < 2 {
                continue;
            }
            let (m, n) = (pair.get(0)?, pair.get(1)?);
            if m.distance < self.config.ratio * n.distance {
                self.points_a
                    .push(a.keypoints.get(m.query_idx as usize)?.pt());
                self.points_b
                    .push(b.keypoints.get(m.train_idx as usize)?.pt());
            }
        }
        Ok(self.points_a.len())
    }

    /// Ratio-test matches from `a` to `b`, then RANSAC on the essential matrix with the
    /// intrinsics of the full-size frame (scaled to the working size here).
    pub fn match_pair(
        &mut self,
        a: &Features,
        b: &Features,
        k: &Intrinsics,
        width: u32,
    ) -> Result<MatchStats, SiftError> {
        let mut stats = MatchStats {
            ratio_matches: self.ratio_matches(a, b)?,
            inliers: 0,
        };
        if stats.ratio_matches < 5 {
            return Ok(stats);
        }
        let s = self.scale(width) as f64;
        *self.camera.at_2d_mut::<f64>(0, 0)? = k.fx as f64 * s;
        *self.camera.at_2d_mut::<f64>(1, 1)? = k.fy as f64 * s;
        *self.camera.at_2d_mut::<f64>(0, 2)? = (k.cx as f64 + 0.5) * s - 0.5;
        *self.camera.at_2d_mut::<f64>(1, 2)? = (k.cy as f64 + 0.5) * s - 0.5;
        *self.camera.at_2d_mut::<f64>(2, 2)? = 1.0;
        let e = calib3d::find_essential_mat(
            &self.points_a,
            &self.points_b,
            &self.camera,
            calib3d::RANSAC,
            0.999,
            self.config.ransac_threshold_px,
            1000,
            &mut self.inlier_mask,
        )?;
        if e.empty() {
            return Ok(stats);
        }
        stats.inliers = opencv::core::count_non_zero(&self.inlier_mask)? as usize;
        Ok(stats)
    }
}
