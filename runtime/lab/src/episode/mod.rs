//! Episode-end rewards — sparse, expensive, run after an episode on its keyframes: the
//! study's COLMAP registration ([`colmap`]), the PSNR of the 3DGS map at held-out poses
//! ([`reward`]), and the terms training adds to an episode's last step on the study's
//! schedule ([`terms`]).

pub mod colmap;
pub mod reward;
pub mod terms;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum EpisodeError {
    #[error("{0}")]
    Colmap(String),
    #[error("map render: {0}")]
    Render(String),
    #[error("invalid episode: {0}")]
    Input(String),
    /// The simulator could not give the held-out views (a bridge that stopped answering).
    #[error("ground truth: {0}")]
    GroundTruth(String),
}

pub use vantage_runtime::reward::mix::EpisodeTerm;
