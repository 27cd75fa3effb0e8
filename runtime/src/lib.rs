//! vantage-runtime: clocks, the fixed-rate loop and its stages, rewards, the CLI.

pub mod clock;
pub mod demo;
pub mod onboard;
pub mod plot;
pub mod policy;
pub mod report;
pub mod reward;
pub mod stats;
