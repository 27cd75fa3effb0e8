//! Keyframes beside the loop: the consumer thread that takes them from the keyframe service
//! ([`consumer`]) and the sink that inserts them into the 3DGS map ([`splat`]).

pub mod consumer;
pub mod splat;
