//! Helpers shared by the runtime's integration tests: unique service names, a hand-driven
//! camera, and policies and scorers whose behaviour a test can predict.
#![allow(dead_code)]

use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use vantage_runtime::agents::Policy;
use vantage_runtime::reward::{RewardError, Score, Scorer};
use vantage_sim_bridge::wire::*;

/// A camera the test drives by hand: publishes whatever header it is given.
pub struct FakeCamera<S: Service> {
    pub publisher: iceoryx2::port::publisher::Publisher<S, [u8], FrameHeader>,
    pub sequence: u64,
    pub width: u32,
    pub height: u32,
    _node: Node<S>,
}

impl<S: Service> FakeCamera<S> {
    pub fn new(names: &ServiceNames, width: u32, height: u32) -> Self {
        let node = NodeBuilder::new().create::<S>().unwrap();
        let publisher = open_frame_service(&node, &names.frames)
            .unwrap()
            .publisher_builder()
            .initial_max_slice_len(frame_layout(width, height, true).0)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .unwrap();
        FakeCamera {
            publisher,
            sequence: 0,
            width,
            height,
            _node: node,
        }
    }

    /// A valid header for the next frame at `t_ns`, camera at `x` metres along +x.
    pub fn header(&self, t_ns: u64, x: f32) -> FrameHeader {
        FrameHeader {
            clock_domain: ClockDomain::Virtual as u32,
            sequence: self.sequence + 1,
            capture_timestamp_ns: t_ns,
            episode_id: 1,
            ..FrameHeader::rgbd(
                self.width,
                self.height,
                Intrinsics::from_hfov(self.width, self.height, 90f32.to_radians()),
                Pose {
                    translation_m: [x, 1.5, 0.0],
                    rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
                },
            )
        }
    }

    /// Publishes `header` over a payload of `len` bytes (depth 2 m, colour a gradient).
    pub fn publish_with_len(&mut self, header: FrameHeader, len: usize) {
        let mut sample = self.publisher.loan_slice(len).unwrap();
        let colour = (self.width * self.height * 3) as usize;
        for (i, b) in sample.payload_mut().iter_mut().enumerate() {
            *b = if i < colour {
                (i % 251) as u8
            } else if i % 2 == 0 {
                0xd0
            } else {
                0x07
            };
        }
        *sample.user_header_mut() = header;
        sample.send().unwrap();
        self.sequence = self.sequence.max(header.sequence);
    }

    pub fn publish(&mut self, header: FrameHeader) {
        let len = frame_layout(self.width, self.height, true).0;
        self.publish_with_len(header, len);
    }
}

/// Plays a fixed sequence of primitives, cyclically.
pub struct Sequence(pub Vec<Primitive>, pub usize);

impl Policy for Sequence {
    fn name(&self) -> &'static str {
        "sequence"
    }
    fn decide(&mut self, _frame: &FrameView, _collided: bool) -> Primitive {
        let p = self.0[self.1 % self.0.len()];
        self.1 += 1;
        p
    }
}

/// Every frame is a keyframe; reward 1.
pub struct EveryFrame;

impl Scorer for EveryFrame {
    fn name(&self) -> &'static str {
        "every_frame"
    }
    fn score(&mut self, _frame: &FrameView) -> Result<Score, RewardError> {
        Ok(Score {
            reward: 1.0,
            keyframe: true,
            keypoints: 0,
            inliers: 0,
        })
    }
}

/// Reward 1 when the camera position changed since the previous frame, else 0.
#[derive(Default)]
pub struct Moved(pub Option<[f32; 3]>);

impl Scorer for Moved {
    fn name(&self) -> &'static str {
        "moved"
    }
    fn score(&mut self, frame: &FrameView) -> Result<Score, RewardError> {
        let t = frame.header.world_from_camera.translation_m;
        let moved = self.0.is_some_and(|p| {
            let d: f32 = p.iter().zip(&t).map(|(a, b)| (a - b) * (a - b)).sum();
            d.sqrt() > 1e-3
        });
        self.0 = Some(t);
        Ok(Score {
            reward: moved as u8 as f32,
            keyframe: false,
            keypoints: 0,
            inliers: 0,
        })
    }
}

#[allow(unused_imports)] // not every test binary drives a scorer by hand
pub use vantage_testkit::frame_of;

/// The embedded simulator on procedural scene `scene`, `size`² frames, start pose `seed`.
pub fn sim(scene: u64, seed: u64, size: u32) -> vantage_sim_bridge::sim::Simulator {
    vantage_testkit::sim(scene, size, size, seed)
}
