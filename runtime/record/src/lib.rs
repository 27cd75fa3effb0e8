//! vantage-record: a run seen in Rerun, live (`--rerun-connect`) or recorded (`--rerun
//! FILE.rrd`), as people who build robots look at their runs.
//!
//! What is logged, under the entity paths of [`paths`]:
//! - per tick, from the loop's [`Tap`](vantage_runtime::tap::Tap) on a thread beside it: the
//!   camera as a pinhole in OpenCV axes with its `world_from_camera` transform in the y-up
//!   world, its RGB and depth, the action, the reward and its SIFT counts, collisions, the
//!   stage latencies and counters as time series, the path as a growing line strip, and each
//!   keyframe as a marked camera with a thumbnail ([`ticks`]);
//! - from the mapper's thread, about once a second: the 3DGS map as Gaussian splats and its
//!   render at the camera's latest pose ([`map`]);
//! - from the offline commands: images and scalars on their own timelines ([`Recording`]).
//!
//! The tick does none of this work: it copies into preallocated slots and the logging
//! thread does the rest (a full queue drops the record and counts it).
//!
//! Without the cargo feature `rerun` (the robot's `.deb`), the types exist and the flags
//! are refused with a message naming the feature.

use std::path::PathBuf;
use thiserror::Error;

#[cfg(feature = "rerun")]
pub mod map;
#[cfg(feature = "rerun")]
mod stream;
#[cfg(feature = "rerun")]
pub mod ticks;

#[cfg(feature = "rerun")]
pub use stream::Recording;
#[cfg(feature = "rerun")]
pub use stream::RunRecorder;
#[cfg(not(feature = "rerun"))]
pub use stub::{Recording, RunRecorder};

/// Every recording's application id: one blueprint (`assets/rerun/vantage.rbl`) lays out
/// them all; the command is the recording's name.
pub const APPLICATION: &str = "vantage";

/// The viewer's default address (Rerun's own default).
pub const DEFAULT_CONNECT: &str = "rerun+http://127.0.0.1:9876/proxy";

/// Entity paths, one place (the recording test reads them back by these names).
pub mod paths {
    pub const WORLD: &str = "world";
    pub const CAMERA: &str = "world/camera";
    pub const CAMERA_IMAGE: &str = "world/camera/image";
    pub const CAMERA_DEPTH: &str = "world/camera/image/depth";
    pub const TRAJECTORY: &str = "world/trajectory";
    pub const KEYFRAMES: &str = "world/keyframes";
    pub const MAP: &str = "world/map";
    pub const MAP_RENDER: &str = "map/render";
    pub const ACTION: &str = "agent/action";
    /// The agent's top-down map (frontier, closeup, a planner-driven network): unknown dark
    /// grey, free light grey, occupied black (green once seen up close), the goal red.
    pub const AGENT_MAP: &str = "agent/map";
    pub const REWARD: &str = "agent/reward";
    pub const COLLIDED: &str = "agent/collided";
    /// SIFT keypoints and inliers of the frame's score (two series).
    pub const SIFT: &str = "agent/sift";
    /// The tick's stage times in ms (a series per stage).
    pub const LATENCY: &str = "latency";
    /// Deadline misses, keyframes, stale ticks, rejected frames, viewer drops.
    pub const COUNTERS: &str = "counters";
    /// The tick timeline (the loop's tick count).
    pub const TICK: &str = "tick";
}

#[derive(Debug, Error)]
pub enum RecordError {
    #[error("this vantage was built without Rerun (`--rerun`, `--rerun-connect`): rebuild with `cargo build -p vantage-cli --features rerun`")]
    NotBuilt,
    #[error("opening the Rerun recording {what}: {message}")]
    Open { what: String, message: String },
    #[error("{0}")]
    Log(String),
}

/// The command-line flags every long-running command takes.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RecordArgs {
    /// Record the run for Rerun into this `.rrd` file (open it with `vantage view FILE`).
    #[arg(long, value_name = "FILE.rrd")]
    pub rerun: Option<PathBuf>,
    /// Stream the run to a Rerun viewer already running on this machine (`vantage view`
    /// with no file starts one), at ADDR (default rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_CONNECT)]
    pub rerun_connect: Option<String>,
    /// Log the camera image of every n-th frame (keyframes always); 0 logs none.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub rerun_image_every: u32,
}

impl RecordArgs {
    pub fn wanted(&self) -> bool {
        self.rerun.is_some() || self.rerun_connect.is_some()
    }

    /// A recording as the flags ask, or `None` when they ask for none.
    pub fn open(&self, application: &'static str) -> Result<Option<Recording>, RecordError> {
        if !self.wanted() {
            return Ok(None);
        }
        Recording::open(self, application).map(Some)
    }
}

#[cfg(not(feature = "rerun"))]
mod stub {
    use super::{RecordArgs, RecordError};

    /// Never made without the `rerun` feature: [`Recording::open`] refuses.
    pub struct Recording {
        never: std::convert::Infallible,
    }

    impl Recording {
        pub fn open(_: &RecordArgs, _: &'static str) -> Result<Self, RecordError> {
            Err(RecordError::NotBuilt)
        }

        pub fn scalar(&self, _: &'static str, _: i64, _: &str, _: f64) {
            match self.never {}
        }
        pub fn image(&self, _: &'static str, _: i64, _: &str, _: &[u8], _: u32, _: u32) {
            match self.never {}
        }
        pub fn flush(&self) {
            match self.never {}
        }
        pub fn trajectory(&self, _: u64, _: &[vantage_sim_bridge::wire::Pose]) {
            match self.never {}
        }
        #[allow(clippy::too_many_arguments)]
        pub fn camera(
            &self,
            _: &str,
            _: i64,
            _: &str,
            _: &vantage_sim_bridge::wire::Pose,
            _: &vantage_sim_bridge::wire::Intrinsics,
            _: &[u8],
            _: (u32, u32),
        ) {
            match self.never {}
        }
        pub fn splats(&self, _: &'static str, _: i64, _: &vantage_recon::gaussians::Gaussians) {
            match self.never {}
        }
    }

    /// Never made without the `rerun` feature.
    pub struct RunRecorder {
        never: std::convert::Infallible,
    }

    impl RunRecorder {
        pub fn start(
            args: &RecordArgs,
            _: &'static str,
            _: u32,
            _: u32,
        ) -> Result<Option<Self>, RecordError> {
            args.open("").map(|r| r.map(|r| match r.never {}))
        }
        pub fn recording(&self) -> &Recording {
            match self.never {}
        }
        pub fn tap(&mut self) -> Option<&mut vantage_runtime::tap::Tap> {
            match self.never {}
        }
        pub fn detach_tap(&mut self) -> Option<vantage_runtime::tap::Tap> {
            match self.never {}
        }
        pub fn wrap_sink(
            &self,
            _: Box<dyn vantage_runtime::keyframes::consumer::KeyframeSink>,
        ) -> Box<dyn vantage_runtime::keyframes::consumer::KeyframeSink> {
            match self.never {}
        }
        pub fn finish(
            self,
            _: u64,
            _: &[vantage_sim_bridge::wire::Pose],
            _: Option<(&mut vantage_recon::mapper::Mapper, u32)>,
        ) -> vantage_runtime::tap::TapStats {
            match self.never {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        record: RecordArgs,
    }

    #[test]
    fn flags_parse_and_connect_defaults_to_the_local_viewer() {
        let c = Cli::parse_from(["x"]);
        assert!(!c.record.wanted());
        assert!(c.record.open("t").unwrap().is_none());
        let c = Cli::parse_from(["x", "--rerun-connect"]);
        assert_eq!(c.record.rerun_connect.as_deref(), Some(DEFAULT_CONNECT));
        let c = Cli::parse_from(["x", "--rerun", "a.rrd", "--rerun-image-every", "3"]);
        assert_eq!(c.record.rerun, Some(PathBuf::from("a.rrd")));
        assert_eq!(c.record.rerun_image_every, 3);
    }

    #[cfg(not(feature = "rerun"))]
    #[test]
    fn without_the_feature_the_flags_are_refused_by_name() {
        let args = RecordArgs {
            rerun: Some("x.rrd".into()),
            ..RecordArgs::default()
        };
        let e = args.open("t").err().expect("refused");
        assert!(e.to_string().contains("--features rerun"), "{e}");
    }
}
