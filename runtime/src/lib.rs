//! vantage-runtime: what runs on the robot. The fixed-rate loop ([`onboard`]) and its clocks,
//! statistics and allocator; the agents that decide; the per-step rewards that score frames
//! and choose keyframes; the keyframe consumer and 3DGS sink beside the loop; the real-time
//! run driver, its settings, the preflight doctor and the robot-side adapters.
//!
//! Training, evaluation, benchmarks and the demo live in `vantage-lab`, which builds on this
//! crate; nothing here depends on it (or on candle).

pub mod adapters;
pub mod agents;
pub mod alloc;
pub mod alloc_probe;
pub mod clock;
pub mod config;
pub mod console;
pub mod doctor;
pub mod files;
pub mod keyframes;
pub mod layered;
pub mod onboard;
pub mod reward;
pub mod run;
pub mod stats;
pub mod tap;
