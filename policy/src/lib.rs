//! The learned camera policy: a small actor-critic CNN, its observation encoding, an
//! allocation-free forward for the onboard loop, and checkpoints; with the `train` feature,
//! PPO and behaviour cloning on `candle`. The robot's build leaves `train` out: inference
//! and [`checkpoint::load`] are plain Rust.
//!
//! A plain library: it knows nothing of iceoryx2, the simulator or the loop. The runtime
//! turns frames into observations with [`obs::encode`] and drives training.

#[cfg(feature = "train")]
pub mod adam;
pub mod arch;
#[cfg(feature = "train")]
pub mod bc;
pub mod checkpoint;
pub mod infer;
pub mod init;
#[cfg(feature = "train")]
pub mod net;
pub mod obs;
#[cfg(feature = "train")]
pub mod ppo;

pub use arch::{ActionSet, Arch, ObsSpec, ACTIONS, FEATURES, MAP_CELL_M, MAP_CHANNELS};
pub use checkpoint::Checkpoint;
pub use infer::Inference;
#[cfg(feature = "train")]
pub use net::ActorCritic;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum PolicyError {
    #[cfg(feature = "train")]
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("{path}: {error}")]
    Io {
        path: std::path::PathBuf,
        error: std::io::Error,
    },
    #[error(transparent)]
    Write(#[from] vantage_files::WriteError),
    #[error("{path}: not a valid checkpoint description: {error}")]
    Json {
        path: std::path::PathBuf,
        error: serde_json::Error,
    },
    #[error("checkpoint {path} does not match: {what}")]
    Mismatch {
        path: std::path::PathBuf,
        what: String,
    },
    #[error("invalid architecture: {0}")]
    Arch(String),
}

pub type Result<T> = std::result::Result<T, PolicyError>;
