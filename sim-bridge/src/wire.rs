//! The wire protocol: what a camera source and the runtime exchange over iceoryx2.
//!
//! Every type is `#[repr(C)]`, [`ZeroCopySend`] and carries a stable `type_name`, so a
//! process written in another language (the Python mirror in `sim-bridge/python/`) opens
//! the same services. Enumerations travel as raw `u32` and are decoded with a typed error,
//! because a peer may send a value this build does not know.
//!
//! Conventions: world in metres, y up; camera axes as OpenCV's (x right, y down, z forward);
//! poses are `world_from_camera`. Timestamps are nanoseconds of the clock named in the header.

use glam::{Quat, Vec3};
use iceoryx2::prelude::*;
use thiserror::Error;

/// Bumped on every change of layout or meaning; a peer with another version is rejected.
pub const PROTOCOL_VERSION: u32 = 1;

/// Tolerance on `|q| - 1` for a pose's rotation quaternion.
pub const UNIT_QUATERNION_TOLERANCE: f32 = 1e-3;

/// A rigid transform `world_from_camera`: a point in the camera frame maps to the world frame
/// by `p_world = rotation * p_camera + translation`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vantage::Pose")]
pub struct Pose {
    /// Camera centre in the world, metres.
    pub translation_m: [f32; 3],
    /// Unit quaternion, `[x, y, z, w]`.
    pub rotation_xyzw: [f32; 4],
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        translation_m: [0.0; 3],
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };

    pub fn from_glam(translation: Vec3, rotation: Quat) -> Self {
        Pose {
            translation_m: translation.to_array(),
            rotation_xyzw: rotation.to_array(),
        }
    }

    pub fn translation(&self) -> Vec3 {
        Vec3::from_array(self.translation_m)
    }

    pub fn rotation(&self) -> Quat {
        Quat::from_array(self.rotation_xyzw)
    }

    /// Rejects NaN/infinite values and rotations that are not unit quaternions.
    pub fn validate(&self) -> Result<(), WireError> {
        let all = self.translation_m.iter().chain(self.rotation_xyzw.iter());
        if all.clone().any(|v| !v.is_finite()) {
            return Err(WireError::NonFinitePose);
        }
        let norm = self.rotation_xyzw.iter().map(|v| v * v).sum::<f32>().sqrt();
        if (norm - 1.0).abs() > UNIT_QUATERNION_TOLERANCE {
            return Err(WireError::NonUnitRotation { norm });
        }
        Ok(())
    }
}

/// Pinhole intrinsics in pixels (OpenCV convention, principal point in pixel coordinates).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vantage::Intrinsics")]
pub struct Intrinsics {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl Intrinsics {
    /// Square pixels, principal point at the image centre, horizontal field of view `hfov_rad`.
    /// OpenCV convention: the centre of pixel (0, 0) is at (0, 0), so the image centre is at
    /// `((w - 1) / 2, (h - 1) / 2)`.
    pub fn from_hfov(width: u32, height: u32, hfov_rad: f32) -> Self {
        let fx = (width as f32 / 2.0) / (hfov_rad / 2.0).tan();
        Intrinsics {
            fx,
            fy: fx,
            cx: (width as f32 - 1.0) / 2.0,
            cy: (height as f32 - 1.0) / 2.0,
        }
    }

    /// Projects a point in the camera frame (z forward) to pixel coordinates.
    pub fn project(&self, p_camera: Vec3) -> Option<glam::Vec2> {
        (p_camera.z > 0.0).then(|| {
            glam::Vec2::new(
                self.fx * p_camera.x / p_camera.z + self.cx,
                self.fy * p_camera.y / p_camera.z + self.cy,
            )
        })
    }
}

/// Nanoseconds of `CLOCK_MONOTONIC`: the live time base every process on one host shares.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Which clock a timestamp was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ClockDomain {
    /// `CLOCK_MONOTONIC` of the host, nanoseconds.
    Monotonic = 1,
    /// The virtual clock of a lock-step run, nanoseconds since its start.
    Virtual = 2,
}

/// Where a frame's pose came from, so consumers can decide how much to trust it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PoseQuality {
    /// No pose available; `world_from_camera` must not be used.
    Invalid = 0,
    /// Estimated by odometry/VIO on a robot.
    Estimated = 1,
    /// Exact, from a simulator.
    GroundTruth = 2,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PixelFormat {
    /// 3 bytes per pixel, row-major, no padding between rows.
    Rgb8 = 1,
}

impl PixelFormat {
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Rgb8 => 3,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum DepthFormat {
    /// No depth plane in this frame.
    None = 0,
    /// `u16` millimetres (native endianness), 0 = invalid; range up to 65.535 m.
    U16Millimetres = 1,
}

/// A discrete motion primitive. Extensible: new primitives get new numbers, old ones keep theirs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Primitive {
    Stop = 0,
    MoveForward = 1,
    TurnLeft = 2,
    TurnRight = 3,
}

impl Primitive {
    /// The primitives a policy chooses among, in logit order.
    pub const MOTIONS: [Primitive; 3] = [
        Primitive::MoveForward,
        Primitive::TurnLeft,
        Primitive::TurnRight,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Primitive::Stop => "stop",
            Primitive::MoveForward => "move_forward",
            Primitive::TurnLeft => "turn_left",
            Primitive::TurnRight => "turn_right",
        }
    }
}

/// Motion state reported with each step result.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum MotionState {
    /// The primitive finished (lock-step: always).
    Done = 0,
    /// Real-time mode: the primitive is still executing.
    InProgress = 1,
    /// The action's time-to-live expired and the agent stopped by itself.
    Expired = 2,
    /// The action was rejected (unknown primitive, unknown frame, wrong version).
    Rejected = 3,
}

macro_rules! wire_enum_decode {
    ($ty:ident, $field:literal, [$($variant:ident),+]) => {
        impl TryFrom<u32> for $ty {
            type Error = WireError;
            fn try_from(raw: u32) -> Result<Self, WireError> {
                $(if raw == $ty::$variant as u32 { return Ok($ty::$variant); })+
                Err(WireError::UnknownEnum { field: $field, value: raw })
            }
        }
    };
}
wire_enum_decode!(ClockDomain, "clock_domain", [Monotonic, Virtual]);
wire_enum_decode!(
    PoseQuality,
    "pose_quality",
    [Invalid, Estimated, GroundTruth]
);
wire_enum_decode!(PixelFormat, "pixel_format", [Rgb8]);
wire_enum_decode!(DepthFormat, "depth_format", [None, U16Millimetres]);
wire_enum_decode!(
    Primitive,
    "primitive",
    [Stop, MoveForward, TurnLeft, TurnRight]
);
wire_enum_decode!(
    MotionState,
    "motion_state",
    [Done, InProgress, Expired, Rejected]
);
wire_enum_decode!(
    ControlKind,
    "control kind",
    [NewEpisode, RenderAtPose, RenderAtNavigablePose]
);
wire_enum_decode!(ControlStatus, "control status", [Done, Refused]);

/// The user header of the camera-frame slice service (`[u8]` payload).
///
/// The payload holds the colour plane at offset 0 (`width * height * bytes_per_pixel`) and,
/// when `depth_format` is not `None`, a depth plane at `depth_offset` (2-byte aligned).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vantage::FrameHeader")]
pub struct FrameHeader {
    pub protocol_version: u32,
    /// [`ClockDomain`] of `capture_timestamp_ns`.
    pub clock_domain: u32,
    /// Monotonically increasing per source, starting at 1.
    pub sequence: u64,
    pub capture_timestamp_ns: u64,
    /// Sequence number of the action this frame is the result of; 0 = none (first frame,
    /// or a frame captured while no action was running).
    pub answers_action: u64,
    /// Episode this frame belongs to (changes on reset).
    pub episode_id: u64,
    pub world_from_camera: Pose,
    /// [`PoseQuality`].
    pub pose_quality: u32,
    pub intrinsics: Intrinsics,
    pub width: u32,
    pub height: u32,
    /// [`PixelFormat`].
    pub pixel_format: u32,
    /// [`DepthFormat`].
    pub depth_format: u32,
    /// Byte offset of the depth plane in the payload (meaningful only with a depth format).
    pub depth_offset: u32,
}

impl Default for FrameHeader {
    fn default() -> Self {
        FrameHeader {
            protocol_version: PROTOCOL_VERSION,
            clock_domain: ClockDomain::Monotonic as u32,
            sequence: 0,
            capture_timestamp_ns: 0,
            answers_action: 0,
            episode_id: 0,
            world_from_camera: Pose::IDENTITY,
            pose_quality: PoseQuality::Invalid as u32,
            intrinsics: Intrinsics {
                fx: 1.0,
                fy: 1.0,
                cx: 0.0,
                cy: 0.0,
            },
            width: 0,
            height: 0,
            pixel_format: PixelFormat::Rgb8 as u32,
            depth_format: DepthFormat::None as u32,
            depth_offset: 0,
        }
    }
}

impl FrameHeader {
    /// An RGB8 frame of `width × height` with its u16-millimetre depth plane, at
    /// `world_from_camera` with a ground-truth pose: the simulator's frame, which tests and
    /// tools build beside it. Sequence, episode and timestamps stay at their defaults.
    pub fn rgbd(
        width: u32,
        height: u32,
        intrinsics: Intrinsics,
        world_from_camera: Pose,
    ) -> FrameHeader {
        FrameHeader {
            world_from_camera,
            pose_quality: PoseQuality::GroundTruth as u32,
            intrinsics,
            width,
            height,
            depth_format: DepthFormat::U16Millimetres as u32,
            depth_offset: frame_layout(width, height, true).1,
            ..FrameHeader::default()
        }
    }
}

/// Size in bytes and depth offset of a frame payload with the given geometry.
pub fn frame_layout(width: u32, height: u32, with_depth: bool) -> (usize, u32) {
    let colour = width as usize * height as usize * PixelFormat::Rgb8.bytes_per_pixel();
    if !with_depth {
        return (colour, 0);
    }
    let depth_offset = colour.next_multiple_of(2);
    (
        depth_offset + width as usize * height as usize * 2,
        depth_offset as u32,
    )
}

/// Writes depth in metres as the depth plane ([`DepthFormat::U16Millimetres`], native byte
/// order) into `out` (2 bytes per pixel): rounded to millimetres, at least 1 mm where there is
/// depth (0 means none), saturating at 65.535 m.
pub fn write_depth_mm(depth_m: &[f32], out: &mut [u8]) {
    for (d, o) in depth_m.iter().zip(out.chunks_exact_mut(2)) {
        let mm = if *d > 0.0 {
            (d * 1000.0).round().clamp(1.0, 65535.0) as u16
        } else {
            0
        };
        o.copy_from_slice(&mm.to_ne_bytes());
    }
}

/// A validated, borrowed view of one frame: header plus the planes inside the payload.
/// Borrowing keeps the pixels in shared memory (zero copy).
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    pub header: &'a FrameHeader,
    /// RGB8 bytes, `width * height * 3`.
    pub rgb: &'a [u8],
    /// Depth in millimetres, `width * height`, when present.
    pub depth_mm: Option<&'a [u16]>,
}

impl<'a> FrameView<'a> {
    /// Checks every field a consumer relies on; the error names what was wrong.
    pub fn new(header: &'a FrameHeader, payload: &'a [u8]) -> Result<Self, WireError> {
        if header.protocol_version != PROTOCOL_VERSION {
            return Err(WireError::Version {
                got: header.protocol_version,
            });
        }
        ClockDomain::try_from(header.clock_domain)?;
        let quality = PoseQuality::try_from(header.pose_quality)?;
        if quality != PoseQuality::Invalid {
            header.world_from_camera.validate()?;
        }
        let format = PixelFormat::try_from(header.pixel_format)?;
        let depth_format = DepthFormat::try_from(header.depth_format)?;
        if header.width == 0 || header.height == 0 {
            return Err(WireError::EmptyImage);
        }
        let k = header.intrinsics;
        let focal = |f: f32| (MIN_FOCAL_PX..=MAX_FOCAL_PX).contains(&f);
        let centre = |c: f32| c.abs() <= MAX_PRINCIPAL_POINT_PX;
        if !(focal(k.fx) && focal(k.fy) && centre(k.cx) && centre(k.cy)) {
            return Err(WireError::BadIntrinsics {
                fx: k.fx,
                fy: k.fy,
                cx: k.cx,
                cy: k.cy,
            });
        }
        // u32 × u32 × 3 overflows 64 bits: a size no payload could hold is too short anyway
        let pixels = header.width as usize * header.height as usize;
        let colour_len = pixels.saturating_mul(format.bytes_per_pixel());
        if payload.len() < colour_len {
            return Err(WireError::PayloadTooShort {
                plane: "colour",
                needed: colour_len,
                got: payload.len(),
            });
        }
        let depth_mm = match depth_format {
            DepthFormat::None => None,
            DepthFormat::U16Millimetres => {
                let start = header.depth_offset as usize;
                let end = start.saturating_add(pixels.saturating_mul(2));
                if start < colour_len {
                    return Err(WireError::DepthOverlapsColour { offset: start });
                }
                if payload.len() < end {
                    return Err(WireError::PayloadTooShort {
                        plane: "depth",
                        needed: end,
                        got: payload.len(),
                    });
                }
                let plane = bytemuck::try_cast_slice::<u8, u16>(&payload[start..end])
                    .map_err(|_| WireError::DepthMisaligned { offset: start })?;
                Some(plane)
            }
        };
        Ok(FrameView {
            header,
            rgb: &payload[..colour_len],
            depth_mm,
        })
    }

    pub fn pose_quality(&self) -> PoseQuality {
        // validated in `new`
        PoseQuality::try_from(self.header.pose_quality).unwrap_or(PoseQuality::Invalid)
    }
}

/// An owned copy of one frame, for work after the loop has let the sample go: an episode's
/// keyframes kept for its end-of-episode rewards, evaluation and export. The payload is held
/// in 16-bit words so the depth plane is always aligned for [`FrameView`].
#[derive(Debug, Clone, PartialEq)]
pub struct OwnedFrame {
    pub header: FrameHeader,
    words: Vec<u16>,
    len: usize,
}

impl OwnedFrame {
    /// Copies a validated frame (its colour and depth planes at [`frame_layout`]'s offsets).
    pub fn of(frame: &FrameView) -> Self {
        let mut header = *frame.header;
        let (len, depth_offset) =
            frame_layout(header.width, header.height, frame.depth_mm.is_some());
        let mut words = vec![0u16; len.div_ceil(2)];
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut words);
        bytes[..frame.rgb.len()].copy_from_slice(frame.rgb);
        if let Some(d) = frame.depth_mm {
            let o = depth_offset as usize;
            bytes[o..o + 2 * d.len()].copy_from_slice(bytemuck::cast_slice(d));
            header.depth_offset = depth_offset;
        }
        OwnedFrame { header, words, len }
    }

    pub fn payload(&self) -> &[u8] {
        &bytemuck::cast_slice(&self.words)[..self.len]
    }

    pub fn view(&self) -> FrameView<'_> {
        FrameView::new(&self.header, self.payload()).expect("validated when it was copied")
    }
}

/// A motion command from the runtime to the camera/motion side.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vantage::Action")]
pub struct Action {
    pub protocol_version: u32,
    /// [`Primitive`].
    pub primitive: u32,
    /// Monotonically increasing per runtime, starting at 1.
    pub sequence: u64,
    /// When it was decided, nanoseconds of the runtime's clock.
    pub timestamp_ns: u64,
    /// Sequence number of the frame the decision was taken on.
    pub decided_on_frame: u64,
    /// After this many nanoseconds past `timestamp_ns` without a newer action, the motion
    /// side stops by itself (deadman). 0 = no deadline.
    pub time_to_live_ns: u64,
}

impl Action {
    pub fn new(sequence: u64, primitive: Primitive, decided_on_frame: u64, now_ns: u64) -> Self {
        Action {
            protocol_version: PROTOCOL_VERSION,
            primitive: primitive as u32,
            sequence,
            timestamp_ns: now_ns,
            decided_on_frame,
            time_to_live_ns: 1_000_000_000,
        }
    }

    pub fn decode(&self) -> Result<Primitive, WireError> {
        if self.protocol_version != PROTOCOL_VERSION {
            return Err(WireError::Version {
                got: self.protocol_version,
            });
        }
        Primitive::try_from(self.primitive)
    }
}

/// What the camera/motion side reports after executing (or while executing) an action.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vantage::StepResult")]
pub struct StepResult {
    pub protocol_version: u32,
    /// [`MotionState`].
    pub motion_state: u32,
    /// The action this result reports on.
    pub action_sequence: u64,
    /// The first frame captured after (or during) the action.
    pub frame_sequence: u64,
    pub episode_id: u64,
    pub timestamp_ns: u64,
    /// 1 when the motion was blocked by the scene (the agent slid or stayed).
    pub collided: u8,
    /// 1 when this step started a new episode (the pose was reset).
    pub reset: u8,
    pub _reserved: [u8; 6],
}

impl StepResult {
    /// The motion state, after the version check; the error names the bad field.
    pub fn decode(&self) -> Result<MotionState, WireError> {
        if self.protocol_version != PROTOCOL_VERSION {
            return Err(WireError::Version {
                got: self.protocol_version,
            });
        }
        MotionState::try_from(self.motion_state)
    }

    pub fn new(action_sequence: u64, frame_sequence: u64, episode_id: u64) -> Self {
        StepResult {
            protocol_version: PROTOCOL_VERSION,
            motion_state: MotionState::Done as u32,
            action_sequence,
            frame_sequence,
            episode_id,
            timestamp_ns: 0,
            collided: 0,
            reset: 0,
            _reserved: [0; 6],
        }
    }
}

/// What a driver (evaluation, training) asks a simulator bridge for besides motion.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlKind {
    /// Reset to the seeded start pose of a new episode; the bridge publishes the episode's
    /// first frame (answering no action) on the frame service.
    NewEpisode = 1,
    /// Render the view at `world_from_camera` without moving the agent (held-out views);
    /// the frame goes on the view service, not the frame service.
    RenderAtPose = 2,
    /// Render the view at a pose drawn with `seed` where the agent could stand (a navigable
    /// position at camera height, a uniform heading), without moving the agent: held-out
    /// views away from the start, from a bridge whose free space the driver does not know.
    /// The pose is the view's `world_from_camera`.
    RenderAtNavigablePose = 3,
}

#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlStatus {
    Done = 0,
    /// Not done; `reason` says why.
    Refused = 1,
}

/// A request on the control service (driver → bridge).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vantage::ControlRequest")]
pub struct ControlRequest {
    pub protocol_version: u32,
    /// [`ControlKind`].
    pub kind: u32,
    /// Increasing per driver and unique across drivers (the client starts at its clock);
    /// the reply names it, and a repeated id is answered without acting twice.
    pub request_id: u64,
    /// `NewEpisode`: the seed of the start pose; `RenderAtNavigablePose`: of the pose.
    pub seed: u64,
    /// `RenderAtPose`: the view wanted.
    pub world_from_camera: Pose,
    pub _reserved: [u8; 4],
}

impl ControlRequest {
    pub fn new_episode(request_id: u64, seed: u64) -> Self {
        ControlRequest {
            protocol_version: PROTOCOL_VERSION,
            kind: ControlKind::NewEpisode as u32,
            request_id,
            seed,
            world_from_camera: Pose::IDENTITY,
            _reserved: [0; 4],
        }
    }

    pub fn render_at(request_id: u64, world_from_camera: Pose) -> Self {
        ControlRequest {
            kind: ControlKind::RenderAtPose as u32,
            world_from_camera,
            ..ControlRequest::new_episode(request_id, 0)
        }
    }

    pub fn render_at_navigable(request_id: u64, seed: u64) -> Self {
        ControlRequest {
            kind: ControlKind::RenderAtNavigablePose as u32,
            ..ControlRequest::new_episode(request_id, seed)
        }
    }

    /// The request's kind, after the version check (and, to render, a valid pose).
    pub fn decode(&self) -> Result<ControlKind, WireError> {
        if self.protocol_version != PROTOCOL_VERSION {
            return Err(WireError::Version {
                got: self.protocol_version,
            });
        }
        let kind = ControlKind::try_from(self.kind)?;
        if kind == ControlKind::RenderAtPose {
            self.world_from_camera.validate()?;
        }
        Ok(kind)
    }
}

/// Bytes of a refusal's reason (UTF-8, NUL-padded).
pub const CONTROL_REASON_BYTES: usize = 112;

/// The bridge's answer to one [`ControlRequest`] (bridge → driver).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vantage::ControlReply")]
pub struct ControlReply {
    pub protocol_version: u32,
    /// [`ControlStatus`].
    pub status: u32,
    pub request_id: u64,
    /// The episode now running (after a `NewEpisode`, the new one).
    pub episode_id: u64,
    /// `NewEpisode`: the sequence of the episode's first frame (frame service);
    /// `RenderAtPose`: the sequence of the view (view service).
    pub frame_sequence: u64,
    pub reason: [u8; CONTROL_REASON_BYTES],
}

impl ControlReply {
    pub fn done(request_id: u64, episode_id: u64, frame_sequence: u64) -> Self {
        ControlReply {
            protocol_version: PROTOCOL_VERSION,
            status: ControlStatus::Done as u32,
            request_id,
            episode_id,
            frame_sequence,
            reason: [0; CONTROL_REASON_BYTES],
        }
    }

    /// A refusal; `reason` is cut at a character boundary to fit.
    pub fn refused(request_id: u64, episode_id: u64, reason: &str) -> Self {
        let mut r = ControlReply::done(request_id, episode_id, 0);
        r.status = ControlStatus::Refused as u32;
        let mut end = reason.len().min(CONTROL_REASON_BYTES);
        while !reason.is_char_boundary(end) {
            end -= 1;
        }
        r.reason[..end].copy_from_slice(&reason.as_bytes()[..end]);
        r
    }

    pub fn reason(&self) -> String {
        let end = self
            .reason
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(CONTROL_REASON_BYTES);
        String::from_utf8_lossy(&self.reason[..end]).into_owned()
    }
}

/// The user header of the keyframe slice service (runtime → mapper). The payload has the
/// frame's layout (colour, then depth at `frame.depth_offset`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vantage::KeyframeHeader")]
pub struct KeyframeHeader {
    /// The header of the camera frame this keyframe copies.
    pub frame: FrameHeader,
    /// Dense per runtime, starting at 1: a consumer sees dropped keyframes as gaps.
    pub keyframe_index: u64,
    /// The keyframe score of the frame.
    pub reward: f32,
    pub keypoints: u32,
    pub inliers: u32,
    pub _reserved: u32,
}

impl Default for KeyframeHeader {
    fn default() -> Self {
        KeyframeHeader {
            frame: FrameHeader::default(),
            keyframe_index: 0,
            reward: 0.0,
            keypoints: 0,
            inliers: 0,
            _reserved: 0,
        }
    }
}

/// Bits of [`Telemetry::flags`].
pub mod telemetry_flags {
    /// A new frame was accepted this tick.
    pub const FRAME: u32 = 1;
    /// The accepted frame became a keyframe.
    pub const KEYFRAME: u32 = 2;
    /// No new frame this tick.
    pub const STALE: u32 = 4;
    /// A frame was rejected at the boundary this tick.
    pub const REJECTED: u32 = 8;
    /// The camera source is considered lost (no frame within the source timeout).
    pub const SOURCE_LOST: u32 = 16;
    /// An action was decided and sent this tick.
    pub const ACTION: u32 = 32;
    /// The tick was started by the camera's frame event (not by the period timer).
    pub const FRAME_EVENT: u32 = 64;
}

/// Per-tick telemetry of the onboard loop (fixed size, sent by copy).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vantage::Telemetry")]
pub struct Telemetry {
    pub protocol_version: u32,
    /// [`ClockDomain`] of `timestamp_ns`.
    pub clock_domain: u32,
    pub tick: u64,
    pub timestamp_ns: u64,
    /// The frame accepted this tick; 0 = none.
    pub frame_sequence: u64,
    /// The action decided this tick; 0 = none.
    pub action_sequence: u64,
    /// The action the frame answers, which `reward` is credited to; 0 = none.
    pub rewarded_action: u64,
    /// [`Primitive`] decided this tick, or `u32::MAX` when none was.
    pub primitive: u32,
    /// [`telemetry_flags`].
    pub flags: u32,
    pub reward: f32,
    pub keypoints: u32,
    pub inliers: u32,
    pub _reserved: u32,
    /// Capture, inference, reward, publish, whole tick (this tick's, nanoseconds).
    pub stage_ns: [u64; 5],
    pub deadline_misses: u64,
    pub keyframes: u64,
    pub rejected_frames: u64,
    pub stale_ticks: u64,
}

impl Default for Telemetry {
    fn default() -> Self {
        Telemetry {
            protocol_version: PROTOCOL_VERSION,
            clock_domain: ClockDomain::Monotonic as u32,
            tick: 0,
            timestamp_ns: 0,
            frame_sequence: 0,
            action_sequence: 0,
            rewarded_action: 0,
            primitive: u32::MAX,
            flags: 0,
            reward: 0.0,
            keypoints: 0,
            inliers: 0,
            _reserved: 0,
            stage_ns: [0; 5],
            deadline_misses: 0,
            keyframes: 0,
            rejected_frames: 0,
            stale_ticks: 0,
        }
    }
}

/// Focal lengths a camera can have, pixels: a one-pixel-wide image with a 179° field of view
/// has 0.0044, a kilometre lens on a 10k sensor 10⁶. Outside this, back-projection and
/// splatting divide by what is nearly zero or multiply by what is nearly infinite.
pub const MIN_FOCAL_PX: f32 = 1e-3;
pub const MAX_FOCAL_PX: f32 = 1e7;
/// The principal point may lie off the image (a crop), not this far off, pixels.
pub const MAX_PRINCIPAL_POINT_PX: f32 = 1e7;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum WireError {
    #[error("protocol version {got} does not match ours ({PROTOCOL_VERSION}); rebuild the peer against the same vantage-sim-bridge")]
    Version { got: u32 },
    #[error("unknown {field} value {value}; the peer speaks a newer protocol or sent garbage")]
    UnknownEnum { field: &'static str, value: u32 },
    #[error("pose contains NaN or infinity; the odometry source must publish finite poses or mark pose_quality Invalid")]
    NonFinitePose,
    #[error(
        "pose rotation is not a unit quaternion (norm {norm}); normalise it before publishing"
    )]
    NonUnitRotation { norm: f32 },
    #[error("frame has zero width or height")]
    EmptyImage,
    #[error("intrinsics fx {fx}, fy {fy}, cx {cx}, cy {cy}: focal lengths must be between {MIN_FOCAL_PX} and {MAX_FOCAL_PX} pixels and the principal point within {MAX_PRINCIPAL_POINT_PX} pixels of the image's corner; publish the camera's calibration in pixels")]
    BadIntrinsics { fx: f32, fy: f32, cx: f32, cy: f32 },
    #[error("payload too short for the {plane} plane: needs {needed} bytes, got {got}; check width, height and pixel format")]
    PayloadTooShort {
        plane: &'static str,
        needed: usize,
        got: usize,
    },
    #[error("depth plane at offset {offset} overlaps the colour plane")]
    DepthOverlapsColour { offset: usize },
    #[error("depth plane at offset {offset} is not 2-byte aligned")]
    DepthMisaligned { offset: usize },
}

/// Names of the services one camera source and one runtime share, under a common prefix
/// (unique per test, per robot or per simulator instance).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    pub frames: String,
    /// The event a camera source raises after each frame; the loop's tick waits on it.
    pub frame_event: String,
    pub actions: String,
    pub step_results: String,
    pub keyframes: String,
    pub keyframe_event: String,
    pub telemetry: String,
    /// Driver → simulator bridge: new episodes and views at given poses.
    pub control: String,
    pub control_replies: String,
    /// Views rendered at requested poses (the frame service's types).
    pub views: String,
}

impl ServiceNames {
    pub fn with_prefix(prefix: &str) -> Self {
        ServiceNames {
            frames: format!("{prefix}/camera/frames"),
            frame_event: format!("{prefix}/camera/frame_event"),
            actions: format!("{prefix}/motion/actions"),
            step_results: format!("{prefix}/motion/step_results"),
            keyframes: format!("{prefix}/mapper/keyframes"),
            keyframe_event: format!("{prefix}/mapper/keyframe_event"),
            telemetry: format!("{prefix}/runtime/telemetry"),
            control: format!("{prefix}/sim/control"),
            control_replies: format!("{prefix}/sim/control_replies"),
            views: format!("{prefix}/sim/views"),
        }
    }
}

impl Default for ServiceNames {
    fn default() -> Self {
        ServiceNames::with_prefix("vantage")
    }
}

#[derive(Debug, Error)]
pub enum ServiceError {
    #[error("invalid service name {name:?}: {reason}")]
    Name { name: String, reason: String },
    #[error("cannot open service {name:?}: {reason}")]
    Open { name: String, reason: String },
}

/// An open failure; one that says the service exists with other types or settings gets
/// the likely cause (a peer on another protocol version, e.g. the Python bridge) and the fix.
fn open_error(name: &str, e: impl std::fmt::Debug) -> ServiceError {
    let mut reason = format!("{e:?}");
    if reason.contains("Incompatible") {
        reason.push_str(&format!(
            ": the service exists with other payload types or settings — the peer (another vantage build, or the Python bridge sim-bridge/python) speaks another wire protocol than this side's version {PROTOCOL_VERSION}; update one of them, or stop the process holding the old service"
        ));
    }
    ServiceError::Open {
        name: name.to_string(),
        reason,
    }
}

fn service_name(name: &str) -> Result<ServiceName, ServiceError> {
    ServiceName::new(name).map_err(|e| ServiceError::Name {
        name: name.to_string(),
        reason: format!("{e:?}"),
    })
}

/// Frame service: `[u8]` slices with a [`FrameHeader`]. The subscriber keeps a small buffer
/// with safe overflow, so a slow reader sees the newest frames and never stalls the camera.
pub type FrameService<S> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [u8], FrameHeader>;
pub type ActionService<S> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, Action, ()>;
pub type StepResultService<S> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, StepResult, ()>;

/// Frame payloads start 8-byte aligned so the depth plane can be borrowed as `&[u16]`.
const PAYLOAD_ALIGNMENT_BYTES: usize = 8;

/// Queue depth of frame subscribers: a loop that reads "the newest" drains it each tick.
pub const FRAME_BUFFER: usize = 4;
/// Queue depth of action and step-result subscribers.
pub const CONTROL_BUFFER: usize = 16;

/// A service of `[u8]` payloads behind a header `H` (frames, keyframes), 8-byte aligned,
/// with safe overflow: a slow reader loses its oldest unread samples, never stalls the writer.
fn open_slices<S: iceoryx2::service::Service, H>(
    node: &Node<S>,
    name: &str,
    buffer: usize,
    history: usize,
    subscribers: usize,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [u8], H>, ServiceError>
where
    H: std::fmt::Debug + ZeroCopySend + 'static,
{
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<[u8]>()
        .user_header::<H>()
        .payload_alignment(Alignment::new(PAYLOAD_ALIGNMENT_BYTES).expect("power of two"))
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(buffer)
        .history_size(history)
        .max_publishers(2)
        .max_subscribers(subscribers)
        .open_or_create()
        .map_err(|e| open_error(name, e))
}

/// A service of fixed-size messages sent by copy, with safe overflow and no history: what
/// actions, step results and telemetry share.
fn open_fixed_size<S: iceoryx2::service::Service, T>(
    node: &Node<S>,
    name: &str,
    buffer: usize,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, T, ()>, ServiceError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(buffer)
        .history_size(0)
        .max_publishers(2)
        .max_subscribers(8)
        .open_or_create()
        .map_err(|e| open_error(name, e))
}

/// An event service with room for `notifiers` and `listeners` ports.
fn open_event<S: iceoryx2::service::Service>(
    node: &Node<S>,
    name: &str,
    notifiers: usize,
    listeners: usize,
) -> Result<EventService<S>, ServiceError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(notifiers)
        .max_listeners(listeners)
        .open_or_create()
        .map_err(|e| open_error(name, e))
}

pub type ControlRequestService<S> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, ControlRequest, ()>;
pub type ControlReplyService<S> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, ControlReply, ()>;
pub type KeyframeService<S> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [u8], KeyframeHeader>;
pub type TelemetryService<S> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, Telemetry, ()>;
/// An event service (the keyframe event, the frame event).
pub type EventService<S> = iceoryx2::service::port_factory::event::PortFactory<S>;

/// Largest queue a keyframe subscriber may ask for; a slow mapper loses the oldest beyond it.
pub const KEYFRAME_BUFFER_MAX: usize = 64;
/// Queue depth of telemetry subscribers.
pub const TELEMETRY_BUFFER: usize = 256;

/// `pub fn NAME(node, name) -> Result<SERVICE<S>, ServiceError>`, each opening (or creating)
/// its service with `OPEN(node, name, SHAPE)`: the services' shapes in one table.
macro_rules! services {
    ($($(#[$meta:meta])* $fn_name:ident -> $service:ident = $open:ident($($arg:expr),*);)*) => {$(
        $(#[$meta])*
        pub fn $fn_name<S: iceoryx2::service::Service>(
            node: &Node<S>,
            name: &str,
        ) -> Result<$service<S>, ServiceError> {
            $open(node, name, $($arg),*)
        }
    )*};
}

services! {
    /// Frames for the loop: a few newest (the loop drains them each tick), the last one kept
    /// for a late subscriber.
    open_frame_service -> FrameService = open_slices(FRAME_BUFFER, 1, 8);
    open_action_service -> ActionService = open_fixed_size(CONTROL_BUFFER);
    open_step_result_service -> StepResultService = open_fixed_size(CONTROL_BUFFER);
    open_control_service -> ControlRequestService = open_fixed_size(CONTROL_BUFFER);
    open_control_reply_service -> ControlReplyService = open_fixed_size(CONTROL_BUFFER);
    /// Copies of accepted keyframes for the mapper, with safe overflow so a slow mapper drops
    /// its oldest unread keyframes instead of stalling the loop.
    open_keyframe_service -> KeyframeService = open_slices(KEYFRAME_BUFFER_MAX, 0, 4);
    /// The event the loop raises after publishing a keyframe; the mapper sleeps on it.
    open_keyframe_event -> EventService = open_event(4, 4);
    /// The event a camera source raises after publishing each frame, so the loop starts its
    /// tick when the frame lands instead of at a phase of its own (one notifier per frame
    /// publisher, one listener per frame subscriber).
    open_frame_event -> EventService = open_event(2, 8);
    open_telemetry_service -> TelemetryService = open_fixed_size(TELEMETRY_BUFFER);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_requests_decode_and_refusals_carry_their_reason() {
        let mut r = ControlRequest::render_at(3, Pose::IDENTITY);
        assert_eq!(r.decode(), Ok(ControlKind::RenderAtPose));
        let n = ControlRequest::render_at_navigable(5, 42);
        assert_eq!(
            (n.decode(), n.seed, n.request_id),
            (Ok(ControlKind::RenderAtNavigablePose), 42, 5)
        );
        r.world_from_camera.rotation_xyzw = [0.0, 0.0, 0.0, 2.0];
        assert!(matches!(r.decode(), Err(WireError::NonUnitRotation { .. })));
        let mut e = ControlRequest::new_episode(4, 9);
        e.protocol_version = 7;
        assert_eq!(e.decode(), Err(WireError::Version { got: 7 }));
        e = ControlRequest::new_episode(4, 9);
        e.kind = 99;
        assert!(matches!(
            e.decode(),
            Err(WireError::UnknownEnum { value: 99, .. })
        ));
        let long = "é".repeat(100);
        let reply = ControlReply::refused(4, 2, &long);
        assert_eq!(reply.status, ControlStatus::Refused as u32);
        assert_eq!(reply.reason(), "é".repeat(CONTROL_REASON_BYTES / 2));
    }

    #[test]
    fn a_service_with_other_types_names_the_protocol() {
        use iceoryx2::prelude::*;
        let node = NodeBuilder::new().create::<local::Service>().unwrap();
        let name = format!("vantage-unit/mismatch/{}", std::process::id());
        let _other = node
            .service_builder(&ServiceName::new(&name).unwrap())
            .publish_subscribe::<u64>()
            .open_or_create()
            .unwrap();
        let e = open_action_service(&node, &name).err().unwrap().to_string();
        assert!(e.contains("wire protocol") && e.contains(&name), "{e}");
    }

    fn good_header(w: u32, h: u32, depth: bool) -> (FrameHeader, Vec<u8>) {
        let (len, off) = frame_layout(w, h, depth);
        let header = FrameHeader {
            width: w,
            height: h,
            depth_format: if depth {
                DepthFormat::U16Millimetres as u32
            } else {
                0
            },
            depth_offset: off,
            pose_quality: PoseQuality::GroundTruth as u32,
            ..Default::default()
        };
        (header, vec![0u8; len + 2])
    }

    #[test]
    fn frame_view_accepts_valid_and_rejects_each_bad_field() {
        let (h, buf) = good_header(5, 3, true);
        // keep the depth plane 2-byte aligned inside an aligned allocation
        let aligned: Vec<u16> = vec![0; buf.len() / 2 + 1];
        let bytes: &[u8] = bytemuck::cast_slice(&aligned);
        let view = FrameView::new(&h, &bytes[..buf.len()]).unwrap();
        assert_eq!(view.rgb.len(), 45);
        assert_eq!(view.depth_mm.unwrap().len(), 15);

        let mut bad = h;
        bad.protocol_version = 99;
        assert_eq!(
            FrameView::new(&bad, bytes).unwrap_err(),
            WireError::Version { got: 99 }
        );
        let mut bad = h;
        bad.pixel_format = 7;
        assert!(matches!(
            FrameView::new(&bad, bytes),
            Err(WireError::UnknownEnum {
                field: "pixel_format",
                ..
            })
        ));
        let mut bad = h;
        bad.world_from_camera.translation_m[1] = f32::NAN;
        assert_eq!(
            FrameView::new(&bad, bytes).unwrap_err(),
            WireError::NonFinitePose
        );
        let mut bad = h;
        bad.world_from_camera.rotation_xyzw = [0.0, 0.0, 0.0, 2.0];
        assert!(matches!(
            FrameView::new(&bad, bytes),
            Err(WireError::NonUnitRotation { .. })
        ));
        let mut bad = h;
        bad.width = 100;
        assert!(matches!(
            FrameView::new(&bad, bytes),
            Err(WireError::PayloadTooShort {
                plane: "colour",
                ..
            })
        ));
        let mut bad = h;
        bad.depth_offset = 2;
        assert!(matches!(
            FrameView::new(&bad, bytes),
            Err(WireError::DepthOverlapsColour { .. })
        ));
        let mut bad = h;
        bad.depth_offset = 47;
        assert!(matches!(
            FrameView::new(&bad, bytes),
            Err(WireError::DepthMisaligned { .. })
        ));
        // properties of tests/tests/fuzz.rs: a size whose byte count overflows, and
        // intrinsics a consumer would back-project with
        let mut bad = h;
        (bad.width, bad.height) = (u32::MAX, u32::MAX);
        assert!(matches!(
            FrameView::new(&bad, bytes),
            Err(WireError::PayloadTooShort { .. })
        ));
        for (fx, cx) in [
            (f32::NAN, 2.0),
            (0.0, 2.0),
            (-1.0, 2.0),
            (1.0, f32::INFINITY),
            // positive and finite, but no camera's: the mapper's tangent limits became NaN
            (1.1e-38, 2.0),
            (1e9, 2.0),
            (1.0, -3e7),
        ] {
            let mut bad = h;
            bad.intrinsics.fx = fx;
            bad.intrinsics.cx = cx;
            assert!(matches!(
                FrameView::new(&bad, bytes),
                Err(WireError::BadIntrinsics { .. })
            ));
        }
        // an invalid pose is not checked: it is marked as unusable
        let mut ok = h;
        ok.pose_quality = PoseQuality::Invalid as u32;
        ok.world_from_camera.translation_m[0] = f32::NAN;
        assert!(FrameView::new(&ok, bytes).is_ok());
    }

    #[test]
    fn step_results_decode_their_state_and_refuse_another_version() {
        let mut r = StepResult::new(3, 4, 1);
        assert_eq!(r.decode(), Ok(MotionState::Done));
        r.motion_state = MotionState::InProgress as u32;
        assert_eq!(r.decode(), Ok(MotionState::InProgress));
        r.motion_state = 9;
        assert!(matches!(
            r.decode(),
            Err(WireError::UnknownEnum {
                field: "motion_state",
                value: 9
            })
        ));
        r.protocol_version = 2;
        assert_eq!(r.decode(), Err(WireError::Version { got: 2 }));
    }

    #[test]
    fn enums_round_trip_and_reject_unknown() {
        for p in [
            Primitive::Stop,
            Primitive::MoveForward,
            Primitive::TurnLeft,
            Primitive::TurnRight,
        ] {
            assert_eq!(Primitive::try_from(p as u32), Ok(p));
        }
        assert!(Primitive::try_from(42).is_err());
        let mut a = Action::new(1, Primitive::TurnLeft, 3, 10);
        assert_eq!(a.decode(), Ok(Primitive::TurnLeft));
        a.primitive = 9;
        assert!(a.decode().is_err());
    }
}
