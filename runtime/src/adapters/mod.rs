//! Pieces for connecting a real robot: poses from odometry matched to camera frames by
//! timestamp, and motion primitives turned into velocity commands that stop by themselves.
//! The examples `camera_videocapture` and `motion_sink` put them on iceoryx2.

pub mod pose_track;
pub mod velocity;
