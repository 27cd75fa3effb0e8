//! vantage-lab: the offline side of vantage, built on the onboard runtime's own code paths —
//! PPO training ([`train`]), the evaluation protocol ([`eval`]), the benchmarks ([`bench`]),
//! the README's demo ([`demo`]), the episode-end rewards ([`episode`]), the driver of a
//! simulator bridge in another process ([`bridge_driver`]) and the charts they draw.
//!
//! Nothing on the robot depends on this crate: `vantage-runtime` is the onboard library.

pub mod bench;
pub mod bridge_driver;
pub mod chart;
pub mod demo;
pub mod episode;
pub mod error;
pub mod eval;
pub mod plot;
pub mod seeds;
pub mod train;
