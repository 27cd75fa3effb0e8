//! The mapper's speed benchmark lives in `vantage-recon-bench` (also a binary of its own, for
//! machines without the rest of vantage); `vantage bench mapper` runs it from here.

pub use vantage_recon_bench::mapper::*;
