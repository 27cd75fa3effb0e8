//! SIFT for the loop's keyframe reward, in Rust, with every buffer sized when the engine is
//! made: after the first frame, detecting, describing, matching and the geometric check
//! allocate nothing.
//!
//! It follows Lowe's method with OpenCV's parameters and octave layout (the reference it is
//! tested against): a grey image upsampled 2×, three layers per octave, σ 1.6, contrast
//! threshold 0.04, edge threshold 10, 36-bin orientation histograms, 4×4×8 descriptors
//! scaled to 0–255. Matching is brute force with Lowe's ratio; the geometric check is
//! RANSAC over the five-point essential-matrix solver on normalised coordinates, seeded.
//!
//! Where it differs from OpenCV, on purpose: gradients (magnitude and angle) are computed
//! once per pyramid tile that a keypoint's window reaches rather than per sample (same
//! values, less work); only the strongest extrema are oriented, until the feature cap is
//! reached (the keypoints OpenCV would keep, for less work); a frame keeps at most
//! [`Params::capacity`] extrema, the strongest (the overflow is counted); ties at the
//! feature cap are cut at the cap.

// The linear algebra and the image loops index as the formulas they follow do.
#![allow(clippy::needless_range_loop)]

mod blur;
mod describe;
mod detect;
mod eigen;
pub mod essential;
mod image;
pub mod matching;
mod pyramid;
mod rng;
mod simd;

pub use detect::Detector;
pub use essential::{EssentialRansac, RansacParams};
pub use image::{grey_from_rgb, Resampler};
use matching::Packed;
pub use matching::{ratio_matches, Match};

/// Detector settings; [`Params::default`] is OpenCV's `SIFT::create(500, 3, 0.04, 10, 1.6)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    /// Keep at most this many keypoints, strongest first; 0 keeps all (up to `capacity`).
    pub max_features: usize,
    pub octave_layers: usize,
    pub contrast_threshold: f32,
    pub edge_threshold: f32,
    pub sigma: f32,
    /// Start from the image upsampled 2× (Lowe's "octave −1"), as OpenCV does.
    pub upsample: bool,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            max_features: 500,
            octave_layers: 3,
            contrast_threshold: 0.04,
            edge_threshold: 10.0,
            sigma: 1.6,
            upsample: true,
        }
    }
}

impl Params {
    /// Extrema (and keypoints) held per frame before the cap: room for every keypoint of a
    /// textured frame and its extra orientations. Beyond it, the weakest extrema are
    /// dropped and counted in [`Features::overflow`].
    pub fn capacity(&self) -> usize {
        if self.max_features == 0 {
            8192
        } else {
            (self.max_features * 4).max(2048)
        }
    }

    /// Keypoints a frame's [`Features`] can hold.
    pub fn kept(&self) -> usize {
        if self.max_features == 0 {
            self.capacity()
        } else {
            self.max_features
        }
    }
}

/// One keypoint, in the coordinates of the image given to the detector (pixel centres at
/// integers), as OpenCV reports it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Keypoint {
    pub x: f32,
    pub y: f32,
    /// Diameter of the meaningful neighbourhood, pixels.
    pub size: f32,
    /// Degrees in [0, 360), OpenCV's convention (counter-clockwise with y down).
    pub angle: f32,
    /// |DoG| at the refined extremum; the cap keeps the largest.
    pub response: f32,
    /// Pyramid octave, −1 for the upsampled one.
    pub octave: i32,
    /// Layer within the octave (1..=octave_layers) after refinement.
    pub layer: u32,
}

/// A 128-d SIFT descriptor, values 0–255 as OpenCV's float descriptors.
pub type Descriptor = [f32; 128];

/// Keypoints and descriptors of one frame, preallocated by [`Features::for_params`].
#[derive(Debug, Clone, Default)]
pub struct Features {
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<Descriptor>,
    /// Extrema beyond [`Params::capacity`] (the weakest are the ones dropped), and keypoints
    /// that did not fit the candidates' buffer.
    pub overflow: usize,
    /// The descriptors as 16-bit integers laid out for [`ratio_matches`]' dot products,
    /// made by the detector (or [`Features::pack`]).
    packed: Packed,
}

impl Features {
    pub fn for_params(params: &Params) -> Self {
        Features {
            keypoints: Vec::with_capacity(params.kept()),
            descriptors: Vec::with_capacity(params.kept()),
            overflow: 0,
            packed: Packed::with_capacity(params.kept()),
        }
    }

    /// Lays the descriptors out for matching again, after they were set or changed by hand
    /// (the detector does it itself); until then [`ratio_matches`] takes the slower path
    /// that reads `descriptors` directly.
    pub fn pack(&mut self) {
        self.packed.pack(&self.descriptors);
    }

    /// The detector's packing: its descriptors are whole numbers in 0–255 by construction.
    pub(crate) fn pack_detected(&mut self) {
        self.packed.fill(&self.descriptors);
    }

    pub fn len(&self) -> usize {
        self.keypoints.len()
    }
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
}
