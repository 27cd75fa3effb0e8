//! vantage-runtime: clocks, the fixed-rate loop and its stages, rewards, the CLI.

pub mod adapters;
pub mod alloc;
pub mod alloc_probe;
pub mod bench;
pub mod bridge_driver;
pub mod chart;
pub mod clock;
pub mod config;
pub mod demo;
pub mod doctor;
pub mod eval;
pub mod layered;
pub mod mapper;
pub mod mapping;
pub mod onboard;
pub mod plot;
pub mod policy;
pub mod report;
pub mod reward;
pub mod run;
pub mod stats;
pub mod train;
