//! A plain CPU reference of the splatting pipeline — the same maths as the GPU kernels,
//! simple loops: project → bin into 16×16 tiles (depth order kept) → rasterize front to back
//! → backward back to front → chain to the parameters. Tests compare it against central
//! finite differences; the GPU kernels are compared against it. [`footprint`] is the fast path
//! the mapper runs on the CPU: the same outputs, each splat walked over its footprint only.

pub mod backward;
pub mod footprint;
pub mod project;
pub mod rasterize;
pub mod threads;

pub use backward::backward_in_bands;
pub use backward::{backward, PixelGrads};
pub use project::{project, Projected};
pub use rasterize::{bin_tiles, rasterize, rasterize_in_bands, Rendered, Tiles, TILE};
pub use threads::Threads;

/// One frame's splats as rasterize and backward read them: projected, binned into tiles,
/// blended over `background` with the forward pass's cut-offs.
#[derive(Debug, Clone, Copy)]
pub struct Pass<'a> {
    pub splats: &'a [Projected],
    pub tiles: &'a Tiles,
    pub background: glam::Vec3,
    pub cutoffs: &'a Cutoffs,
}

impl<'a> Pass<'a> {
    pub fn new(
        splats: &'a [Projected],
        tiles: &'a Tiles,
        background: glam::Vec3,
        cutoffs: &'a Cutoffs,
    ) -> Self {
        Pass {
            splats,
            tiles,
            background,
            cutoffs,
        }
    }
}

/// The reference's rasterize and backward split the image into this many bands of tile rows,
/// one thread each. Fixed (not the machine's core count) so that backward's per-band sums,
/// added in band order, give the same gradients on every machine. (The fast path shares
/// tiles among any number of threads with the same result: [`footprint::Pipeline`].)
pub const BANDS: usize = 4;

/// Splats with alpha below this are skipped (as in 3DGS).
pub const ALPHA_MIN: f32 = 1.0 / 255.0;

/// The cut-offs of the forward pass. The defaults are 3DGS's; gradient tests use
/// [`Cutoffs::smooth`], where the forward pass has no discontinuity a finite-difference
/// step could straddle (an alpha crossing 1/255 jumps a pixel by ~0.004).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cutoffs {
    /// Splats with alpha below this are skipped.
    pub alpha_min: f32,
    /// Splats reach this many standard deviations (their tile footprint).
    pub sigma_extent: f32,
}

impl Default for Cutoffs {
    fn default() -> Self {
        Cutoffs {
            alpha_min: ALPHA_MIN,
            sigma_extent: 3.0,
        }
    }
}

impl Cutoffs {
    pub fn smooth() -> Self {
        Cutoffs {
            alpha_min: 0.0,
            sigma_extent: 7.0,
        }
    }

    /// How many standard deviations a splat of this opacity reaches: `sigma_extent`, or
    /// fewer where `opacity · exp(-d²/2)` falls below `alpha_min` first (gsplat's
    /// opacity-aware radius: a faint splat lands in fewer tiles' lists and no pixel it could
    /// blend into is lost); `None` when it can blend nowhere.
    pub fn extent(&self, opacity: f32) -> Option<f32> {
        if self.alpha_min <= 0.0 {
            return Some(self.sigma_extent);
        }
        // with a margin far above the rounding of ln and exp
        let reach = self.reach(opacity) + REACH_MARGIN;
        if reach.is_nan() || reach < 0.0 {
            return None;
        }
        Some(self.sigma_extent.min(reach.sqrt()))
    }

    /// The squared Mahalanobis distance within which a splat of this opacity passes
    /// `alpha_min`: alpha ≥ alpha_min ⇔ opacity · exp(-d²/2) ≥ alpha_min ⇔
    /// d² ≤ 2 ln(opacity / alpha_min). Negative where it passes nowhere.
    pub fn reach(&self, opacity: f32) -> f32 {
        2.0 * (opacity / self.alpha_min).ln()
    }
}

/// Added to a splat's reach (in squared standard deviations) before it bounds the tiles it
/// lands in, so that rounding never drops a pixel the cut-off keeps. The WGSL kernels are
/// given this value.
pub(crate) const REACH_MARGIN: f32 = 1e-3;
/// Alpha is clamped to this.
pub const ALPHA_MAX: f32 = 0.99;
/// A pixel stops blending when transmittance would drop below this.
pub const T_MIN: f32 = 1e-4;
/// Screen-space dilation added to every 2D covariance (pixels²), as in 3DGS.
pub const COV2D_DILATION: f32 = 0.3;
/// Splats nearer than this to the camera plane are culled, metres.
pub const NEAR_M: f32 = 0.05;
