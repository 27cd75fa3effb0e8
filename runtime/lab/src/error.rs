//! The one error of the offline commands: training and evaluation fail in the same ways
//! (a simulator, the loop, a reward, a file), so they share one enum.

use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum LabError {
    #[error(transparent)]
    Config(#[from] vantage_runtime::config::ConfigError),
    #[error(transparent)]
    Loop(#[from] vantage_runtime::onboard::LoopError),
    #[error(transparent)]
    Bridge(#[from] vantage_sim_bridge::server::BridgeError),
    #[error(transparent)]
    Control(#[from] vantage_sim_bridge::control::ControlError),
    /// A simulator bridge in another process did not answer, or answered wrongly.
    #[error("external simulator: {0}")]
    External(#[from] crate::bridge_driver::DriverError),
    #[error(transparent)]
    Sim(#[from] vantage_sim_bridge::sim::SimError),
    #[error(transparent)]
    Render(#[from] vantage_sim_bridge::sim::render::RenderError),
    #[error(transparent)]
    Gpu(#[from] vantage_sim_bridge::sim::render::GpuOpenError),
    #[error(transparent)]
    Reward(#[from] vantage_runtime::reward::RewardError),
    #[error(transparent)]
    Sift(#[from] vantage_runtime::reward::sift::SiftError),
    #[error(transparent)]
    Policy(#[from] vantage_policy::PolicyError),
    #[error(transparent)]
    Agent(#[from] vantage_runtime::agents::UnknownAgent),
    #[error(transparent)]
    Episode(#[from] crate::episode::EpisodeError),
    #[error("{path}: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    /// Settings, a run folder or an experiment that cannot be used as asked.
    #[error("{0}")]
    Invalid(String),
    /// A run that cannot go on: a worker thread stopped, a run's own files are unreadable.
    #[error("{0}")]
    Run(String),
    #[error("writing the report: {0}")]
    Report(String),
}

/// Maps an I/O error to [`LabError::Io`] naming `path`.
pub(crate) fn io(path: &Path) -> impl FnOnce(std::io::Error) -> LabError + '_ {
    move |error| LabError::Io {
        path: path.to_owned(),
        error,
    }
}
