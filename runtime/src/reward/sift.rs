//! SIFT keypoints, ratio-test matching and an essential-matrix RANSAC check, by one of two
//! engines behind one type: `native` (`vantage-sift`: ours, every buffer sized on the first
//! frame, nothing allocated after) or `opencv` (OpenCV's, the reference the native engine is
//! tested against; it keeps its `Mat`s and vectors between calls but allocates inside).

use opencv::core::{no_array, DMatch, KeyPoint, Mat, Point2f, Vector, CV_64F, CV_8UC3};
use opencv::prelude::*;
use opencv::{calib3d, features2d, imgproc};
use thiserror::Error;
use vantage_sim_bridge::wire::Intrinsics;

/// This module's results: a [`SiftError`] unless said otherwise.
type Result<T, E = SiftError> = std::result::Result<T, E>;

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

/// `reward.sift.engine`: whose SIFT the loop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SiftBackend {
    /// `vantage-sift`: allocation-free once warm.
    Native,
    /// OpenCV 4's `SIFT`, `BFMatcher` and `findEssentialMat`.
    OpenCv,
}

/// As in the configuration (`native`, `opencv`), for command-line flags.
impl std::str::FromStr for SiftBackend {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        [SiftBackend::Native, SiftBackend::OpenCv]
            .into_iter()
            .find(|b| b.to_string() == s)
            .ok_or_else(|| format!("unknown SIFT engine {s:?}: expected native or opencv"))
    }
}

impl std::fmt::Display for SiftBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            SiftBackend::Native => "native",
            SiftBackend::OpenCv => "opencv",
        })
    }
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
    /// Which implementation runs (docs/design.md: why the default is what it is).
    pub engine: SiftBackend,
}

impl Default for SiftConfig {
    fn default() -> Self {
        SiftConfig {
            working_width: 128,
            max_features: 500,
            ratio: 0.75,
            ransac_threshold_px: 1.0,
            engine: SiftBackend::OpenCv,
        }
    }
}

/// Keypoints and descriptors of one frame, as the engine that detected them keeps them.
#[derive(Debug, Default)]
pub struct Features {
    pub keypoints: Vector<KeyPoint>,
    pub descriptors: Mat,
    pub native: vantage_sift::Features,
    by: Option<SiftBackend>,
}

impl Features {
    pub fn len(&self) -> usize {
        match self.by {
            Some(SiftBackend::Native) => self.native.len(),
            Some(SiftBackend::OpenCv) => self.keypoints.len(),
            None => 0,
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Keypoint positions at the working size (for tests and reports: allocates).
    pub fn positions(&self) -> Vec<[f32; 2]> {
        match self.by {
            Some(SiftBackend::Native) => self.native.keypoints.iter().map(|k| [k.x, k.y]).collect(),
            Some(SiftBackend::OpenCv) => self
                .keypoints
                .iter()
                .map(|k| [k.pt().x, k.pt().y])
                .collect(),
            None => Vec::new(),
        }
    }
}

/// Matches between two frames: after the ratio test, and RANSAC inliers of the essential matrix.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MatchStats {
    pub ratio_matches: usize,
    pub inliers: usize,
}

/// The configured engine: detect, ratio-match, and check a pair's geometry.
pub struct SiftEngine {
    pub config: SiftConfig,
    backend: Box<dyn Engine + Send>,
}

/// A frame as the engines take it: packed RGB8, borrowed (e.g. from shared memory).
#[derive(Clone, Copy)]
struct Frame<'a> {
    rgb: &'a [u8],
    width: u32,
    height: u32,
}

/// What each engine does; [`SiftEngine`] checks the input and scales the camera once for both.
trait Engine {
    fn detect(&mut self, config: &SiftConfig, frame: Frame, out: &mut Features) -> Result<usize>;
    /// Ratio-test matches from `a` to `b` (Lowe's `ratio`), keeping the matched points.
    fn ratio_matches(&mut self, ratio: f32, a: &Features, b: &Features) -> Result<usize>;
    /// RANSAC inliers among the points the last ratio match kept, with the working size's
    /// camera `[fx, fy, cx, cy]`.
    fn inliers(&mut self, config: &SiftConfig, camera: [f64; 4]) -> Result<usize>;
    fn matched_points(&self) -> Vec<([f32; 2], [f32; 2])>;
}

impl SiftEngine {
    pub fn new(config: SiftConfig) -> Result<Self, SiftError> {
        let backend: Box<dyn Engine + Send> = match config.engine {
            SiftBackend::OpenCv => Box::new(OpenCvSift::new(&config)?),
            SiftBackend::Native => Box::new(NativeSift::new(&config)),
        };
        Ok(SiftEngine { config, backend })
    }

    /// Scale from the frame to the working size.
    pub fn scale(&self, width: u32) -> f32 {
        scale(&self.config, width)
    }

    /// Detects on an RGB8 frame that stays where it is (borrowed, not copied: e.g. in shared
    /// memory).
    pub fn detect(
        &mut self,
        rgb: &[u8],
        width: u32,
        height: u32,
        out: &mut Features,
    ) -> Result<usize> {
        let needed = width as usize * height as usize * 3;
        if rgb.len() < needed {
            return Err(SiftError::Size {
                width,
                height,
                needed,
                got: rgb.len(),
            });
        }
        let frame = Frame { rgb, width, height };
        let n = self.backend.detect(&self.config, frame, out)?;
        out.by = Some(self.config.engine);
        Ok(n)
    }

    /// Lowe's ratio-test matches from `a` to `b` (the study's `sift_matches` count); keeps
    /// the matched points for a geometric check.
    pub fn ratio_matches(&mut self, a: &Features, b: &Features) -> Result<usize> {
        self.backend.ratio_matches(self.config.ratio, a, b)
    }

    /// The point pairs the last ratio match kept, at the working size (for tests and
    /// reports: allocates).
    pub fn matched_points(&self) -> Vec<([f32; 2], [f32; 2])> {
        self.backend.matched_points()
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
        // the working size's camera: pixel centres stay centres under the resize
        let camera = [
            k.fx as f64 * s,
            k.fy as f64 * s,
            (k.cx as f64 + 0.5) * s - 0.5,
            (k.cy as f64 + 0.5) * s - 0.5,
        ];
        stats.inliers = self.backend.inliers(&self.config, camera)?;
        Ok(stats)
    }
}

fn scale(config: &SiftConfig, width: u32) -> f32 {
    if config.working_width == 0 || config.working_width >= width {
        1.0
    } else {
        config.working_width as f32 / width as f32
    }
}

fn working_size(config: &SiftConfig, width: u32, height: u32) -> (usize, usize) {
    let s = scale(config, width);
    (
        (width as f32 * s).round() as usize,
        (height as f32 * s).round() as usize,
    )
}

struct OpenCvSift {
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

impl OpenCvSift {
    fn new(config: &SiftConfig) -> Result<Self, SiftError> {
        Ok(OpenCvSift {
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
}

impl Engine for OpenCvSift {
    fn detect(&mut self, config: &SiftConfig, frame: Frame, out: &mut Features) -> Result<usize> {
        let Frame { rgb, width, height } = frame;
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
        let image = if scale(config, width) < 1.0 {
            let (w, h) = working_size(config, width, height);
            let size = opencv::core::Size::new(w as i32, h as i32);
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

    fn ratio_matches(&mut self, ratio: f32, a: &Features, b: &Features) -> Result<usize> {
        self.points_a.clear();
        self.points_b.clear();
        if a.keypoints.len() < 2 || b.keypoints.len() < 2 {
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
            if m.distance < ratio * n.distance {
                self.points_a
                    .push(a.keypoints.get(m.query_idx as usize)?.pt());
                self.points_b
                    .push(b.keypoints.get(m.train_idx as usize)?.pt());
            }
        }
        Ok(self.points_a.len())
    }

    fn inliers(&mut self, config: &SiftConfig, camera: [f64; 4]) -> Result<usize> {
        *self.camera.at_2d_mut::<f64>(0, 0)? = camera[0];
        *self.camera.at_2d_mut::<f64>(1, 1)? = camera[1];
        *self.camera.at_2d_mut::<f64>(0, 2)? = camera[2];
        *self.camera.at_2d_mut::<f64>(1, 2)? = camera[3];
        *self.camera.at_2d_mut::<f64>(2, 2)? = 1.0;
        let e = calib3d::find_essential_mat(
            &self.points_a,
            &self.points_b,
            &self.camera,
            calib3d::RANSAC,
            0.999,
            config.ransac_threshold_px,
            1000,
            &mut self.inlier_mask,
        )?;
        if e.empty() {
            return Ok(0);
        }
        Ok(opencv::core::count_non_zero(&self.inlier_mask)? as usize)
    }

    fn matched_points(&self) -> Vec<([f32; 2], [f32; 2])> {
        self.points_a
            .iter()
            .zip(self.points_b.iter())
            .map(|(p, q)| ([p.x, p.y], [q.x, q.y]))
            .collect()
    }
}

/// The native engine's buffers, sized for one frame size on its first frame.
struct NativeSift {
    params: vantage_sift::Params,
    frame: (u32, u32),
    detector: Option<vantage_sift::Detector>,
    resampler: Option<vantage_sift::Resampler>,
    grey: Vec<u8>,
    small: Vec<u8>,
    matches: Vec<vantage_sift::Match>,
    points_a: Vec<[f32; 2]>,
    points_b: Vec<[f32; 2]>,
    norm_a: Vec<[f64; 2]>,
    norm_b: Vec<[f64; 2]>,
    ransac: vantage_sift::EssentialRansac,
}

impl NativeSift {
    fn new(config: &SiftConfig) -> Self {
        let params = vantage_sift::Params {
            max_features: config.max_features.max(0) as usize,
            ..vantage_sift::Params::default()
        };
        let n = params.kept();
        NativeSift {
            params,
            frame: (0, 0),
            detector: None,
            resampler: None,
            grey: Vec::new(),
            small: Vec::new(),
            matches: Vec::with_capacity(n),
            points_a: Vec::with_capacity(n),
            points_b: Vec::with_capacity(n),
            norm_a: Vec::with_capacity(n),
            norm_b: Vec::with_capacity(n),
            ransac: vantage_sift::EssentialRansac::new(vantage_sift::RansacParams::default(), n),
        }
    }

    /// Sizes every buffer for `width × height` frames (on the first frame, or a new size).
    fn prepare(&mut self, config: &SiftConfig, width: u32, height: u32) {
        let full = (width as usize, height as usize);
        let (w, h) = working_size(config, width, height);
        self.grey = vec![0; full.0 * full.1];
        self.resampler = ((w, h) != full).then(|| vantage_sift::Resampler::new(full, (w, h)));
        self.small = vec![0; w * h];
        self.detector = Some(vantage_sift::Detector::new(self.params, w, h));
        self.frame = (width, height);
    }
}

impl Engine for NativeSift {
    fn detect(&mut self, config: &SiftConfig, frame: Frame, out: &mut Features) -> Result<usize> {
        let Frame { rgb, width, height } = frame;
        if self.frame != (width, height) || self.detector.is_none() {
            self.prepare(config, width, height);
        }
        if out.native.keypoints.capacity() < self.params.kept() {
            out.native = vantage_sift::Features::for_params(&self.params);
        }
        vantage_sift::grey_from_rgb(rgb, &mut self.grey);
        let image = match &mut self.resampler {
            Some(r) => {
                r.resize(&self.grey, &mut self.small);
                &self.small
            }
            None => &self.grey,
        };
        if let Some(d) = &mut self.detector {
            d.detect(image, &mut out.native);
        }
        Ok(out.native.len())
    }

    fn ratio_matches(&mut self, ratio: f32, a: &Features, b: &Features) -> Result<usize> {
        self.points_a.clear();
        self.points_b.clear();
        vantage_sift::ratio_matches(&a.native, &b.native, ratio, &mut self.matches);
        for m in &self.matches {
            let p = a.native.keypoints[m.a as usize];
            let q = b.native.keypoints[m.b as usize];
            self.points_a.push([p.x, p.y]);
            self.points_b.push([q.x, q.y]);
        }
        Ok(self.matches.len())
    }

    /// `findEssentialMat`'s contract: points normalised by the camera, the pixel threshold
    /// divided by the mean focal length.
    fn inliers(&mut self, config: &SiftConfig, camera: [f64; 4]) -> Result<usize> {
        let [fx, fy, cx, cy] = camera;
        let norm = |p: &[f32; 2]| [(p[0] as f64 - cx) / fx, (p[1] as f64 - cy) / fy];
        self.norm_a.clear();
        self.norm_b.clear();
        self.norm_a.extend(self.points_a.iter().map(norm));
        self.norm_b.extend(self.points_b.iter().map(norm));
        self.ransac.params.threshold = config.ransac_threshold_px / ((fx + fy) / 2.0);
        Ok(self
            .ransac
            .estimate(&self.norm_a, &self.norm_b)
            .map_or(0, |e| e.inliers))
    }

    fn matched_points(&self) -> Vec<([f32; 2], [f32; 2])> {
        self.points_a
            .iter()
            .copied()
            .zip(self.points_b.iter().copied())
            .collect()
    }
}
