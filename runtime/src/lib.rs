//! vantage-runtime: clocks, the fixed-rate loop and its stages, rewards, the CLI.

pub mod reward;
