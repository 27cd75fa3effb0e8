//! Episode-end rewards — sparse, expensive, run beside the loop after an episode: the
//! study's COLMAP registration count and the PSNR of the map's renders at held-out poses.
//! Training's schedule of them is [`super::terms::EpisodeRewards::due`].

use super::EpisodeError;
use vantage_recon::metrics::psnr_u8;
use vantage_sim_bridge::wire::{Intrinsics, Pose};

/// One captured frame of an episode (owned: episode rewards run after the loop).
#[derive(Debug, Clone)]
pub struct CapturedFrame {
    pub rgb: Vec<u8>,
    pub world_from_camera: Pose,
}

/// The frames an episode captured (its keyframes), all of one camera.
#[derive(Debug, Clone)]
pub struct EpisodeCapture {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    pub frames: Vec<CapturedFrame>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeScore {
    /// In the reward's own unit (images registered, dB).
    pub raw: f32,
    /// About 0–1, so rewards of different units can be summed.
    pub normalised: f32,
}

pub trait EpisodeReward {
    fn name(&self) -> &'static str;
    fn evaluate(&mut self, episode: &EpisodeCapture) -> Result<EpisodeScore, EpisodeError>;
}

/// The camera a view is rendered with: its intrinsics and size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewCamera {
    pub intrinsics: Intrinsics,
    pub width: u32,
    pub height: u32,
}

/// Renders a view at a pose into `rgb` (RGB8, the camera's `width × height`): the map's
/// render, or the ground truth of a simulator.
pub trait ViewRenderer {
    fn render(
        &mut self,
        world_from_camera: &Pose,
        cam: &ViewCamera,
        rgb: &mut [u8],
    ) -> Result<(), String>;
}

/// `psnr`: mean PSNR of the map's renders against ground truth at held-out poses; normalised
/// by 40 dB (a good 3DGS reconstruction, and above the study's best of 37.26) and clamped
/// to [0, 1]. The map is whatever implements [`ViewRenderer`] — the 3DGS mapper once it
/// lands.
pub struct PsnrReward<M: ViewRenderer, G: ViewRenderer> {
    pub map: M,
    pub ground_truth: G,
    pub held_out: Vec<Pose>,
    map_rgb: Vec<u8>,
    truth_rgb: Vec<u8>,
}

/// The PSNR that normalises to 1.0, dB.
pub const PSNR_FULL_DB: f32 = 40.0;
/// PSNR of identical images is infinite; it counts as this much, dB.
pub const PSNR_CAP_DB: f32 = 60.0;

impl<M: ViewRenderer, G: ViewRenderer> PsnrReward<M, G> {
    pub fn new(map: M, ground_truth: G, held_out: Vec<Pose>) -> Self {
        PsnrReward {
            map,
            ground_truth,
            held_out,
            map_rgb: Vec::new(),
            truth_rgb: Vec::new(),
        }
    }
}

impl<M: ViewRenderer, G: ViewRenderer> EpisodeReward for PsnrReward<M, G> {
    fn name(&self) -> &'static str {
        "psnr"
    }

    fn evaluate(&mut self, episode: &EpisodeCapture) -> Result<EpisodeScore, EpisodeError> {
        if self.held_out.is_empty() {
            return Err(EpisodeError::Input(
                "no held-out poses to evaluate PSNR at".into(),
            ));
        }
        let cam = ViewCamera {
            intrinsics: episode.intrinsics,
            width: episode.width,
            height: episode.height,
        };
        let n = (cam.width * cam.height * 3) as usize;
        self.map_rgb.resize(n, 0);
        self.truth_rgb.resize(n, 0);
        let mut total = 0.0;
        for pose in &self.held_out {
            self.map
                .render(pose, &cam, &mut self.map_rgb)
                .map_err(EpisodeError::Render)?;
            self.ground_truth
                .render(pose, &cam, &mut self.truth_rgb)
                .map_err(EpisodeError::Render)?;
            total += psnr_u8(&self.map_rgb, &self.truth_rgb).min(PSNR_CAP_DB);
        }
        let raw = total / self.held_out.len() as f32;
        Ok(EpisodeScore {
            raw,
            normalised: (raw / PSNR_FULL_DB).clamp(0.0, 1.0),
        })
    }
}
