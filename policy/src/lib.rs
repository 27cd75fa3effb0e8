//! The learned camera policy: a small actor-critic CNN, its observation encoding, PPO and
//! behaviour cloning on `candle`, an allocation-free forward for the onboard loop, and
//! checkpoints.
//!
//! A plain library: it knows nothing of iceoryx2, the simulator or the loop. The runtime
//! turns frames into observations with [`obs::encode`] and drives training.

pub mod adam;
pub mod arch;
pub mod bc;
pub mod checkpoint;
pub mod infer;
pub mod init;
pub mod net;
pub mod obs;
pub mod ppo;

pub use arch::{Arch, ObsSpec, ACTIONS, FEATURES};
pub use checkpoint::Checkpoint;
pub use infer::Inference;
pub use net::ActorCritic;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum PolicyError {
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("{path}: {error}")]
    Io {
        path: std::path::PathBuf,
        error: std::io::Error,
    },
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
