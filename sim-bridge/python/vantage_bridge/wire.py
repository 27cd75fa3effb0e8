"""ctypes mirror of `vantage_sim_bridge::wire`.

Every structure here must have exactly the size, alignment and field offsets of its Rust
twin; `cargo test -p vantage-sim-bridge python_mirror` compares them. `type_name()` gives
the `#[type_name]` of the Rust type, which iceoryx2 (Python package 0.10.0, which calls it)
uses to check that both sides of a service agree on the payload.

Run `python3 -m vantage_bridge.wire --layout` to print the layout as JSON.
"""

import ctypes
import json
import sys

PROTOCOL_VERSION = 1
# tolerance on |q| - 1 for a pose's rotation, as `wire::UNIT_QUATERNION_TOLERANCE`
UNIT_QUATERNION_TOLERANCE = 1e-3

# enumerations travel as u32
CLOCK_MONOTONIC, CLOCK_VIRTUAL = 1, 2
POSE_INVALID, POSE_ESTIMATED, POSE_GROUND_TRUTH = 0, 1, 2
PIXEL_RGB8 = 1
DEPTH_NONE, DEPTH_U16_MM = 0, 1
STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2, 3
MOTION_DONE, MOTION_IN_PROGRESS, MOTION_EXPIRED, MOTION_REJECTED = 0, 1, 2, 3


class Pose(ctypes.Structure):
    """world_from_camera: p_world = R * p_camera + t; OpenCV camera axes, y-up world."""

    @staticmethod
    def type_name():
        return "vantage::Pose"

    _fields_ = [
        ("translation_m", ctypes.c_float * 3),
        ("rotation_xyzw", ctypes.c_float * 4),
    ]


class Intrinsics(ctypes.Structure):
    @staticmethod
    def type_name():
        return "vantage::Intrinsics"

    _fields_ = [
        ("fx", ctypes.c_float),
        ("fy", ctypes.c_float),
        ("cx", ctypes.c_float),
        ("cy", ctypes.c_float),
    ]


class FrameHeader(ctypes.Structure):
    @staticmethod
    def type_name():
        return "vantage::FrameHeader"

    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("clock_domain", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("capture_timestamp_ns", ctypes.c_uint64),
        ("answers_action", ctypes.c_uint64),
        ("episode_id", ctypes.c_uint64),
        ("world_from_camera", Pose),
        ("pose_quality", ctypes.c_uint32),
        ("intrinsics", Intrinsics),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("pixel_format", ctypes.c_uint32),
        ("depth_format", ctypes.c_uint32),
        ("depth_offset", ctypes.c_uint32),
    ]


class Action(ctypes.Structure):
    @staticmethod
    def type_name():
        return "vantage::Action"

    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("primitive", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("timestamp_ns", ctypes.c_uint64),
        ("decided_on_frame", ctypes.c_uint64),
        ("time_to_live_ns", ctypes.c_uint64),
    ]


class StepResult(ctypes.Structure):
    @staticmethod
    def type_name():
        return "vantage::StepResult"

    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("motion_state", ctypes.c_uint32),
        ("action_sequence", ctypes.c_uint64),
        ("frame_sequence", ctypes.c_uint64),
        ("episode_id", ctypes.c_uint64),
        ("timestamp_ns", ctypes.c_uint64),
        ("collided", ctypes.c_uint8),
        ("reset", ctypes.c_uint8),
        ("_reserved", ctypes.c_uint8 * 6),
    ]


CONTROL_NEW_EPISODE, CONTROL_RENDER_AT_POSE, CONTROL_RENDER_AT_NAVIGABLE_POSE = 1, 2, 3
CONTROL_DONE, CONTROL_REFUSED = 0, 1
CONTROL_REASON_BYTES = 112


class ControlRequest(ctypes.Structure):
    """Driver -> bridge: a new episode (seed) or a view at a pose (world_from_camera)."""

    @staticmethod
    def type_name():
        return "vantage::ControlRequest"

    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("kind", ctypes.c_uint32),
        ("request_id", ctypes.c_uint64),
        ("seed", ctypes.c_uint64),
        ("world_from_camera", Pose),
        ("_reserved", ctypes.c_uint8 * 4),
    ]


class ControlReply(ctypes.Structure):
    @staticmethod
    def type_name():
        return "vantage::ControlReply"

    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("request_id", ctypes.c_uint64),
        ("episode_id", ctypes.c_uint64),
        ("frame_sequence", ctypes.c_uint64),
        ("reason", ctypes.c_uint8 * CONTROL_REASON_BYTES),
    ]

    def set_reason(self, text):
        """UTF-8, cut at a character boundary to fit, NUL-padded."""
        data = text.encode("utf-8")[:CONTROL_REASON_BYTES]
        data = data.decode("utf-8", errors="ignore").encode("utf-8")
        ctypes.memset(self.reason, 0, CONTROL_REASON_BYTES)
        ctypes.memmove(self.reason, data, len(data))


class KeyframeHeader(ctypes.Structure):
    @staticmethod
    def type_name():
        return "vantage::KeyframeHeader"

    _fields_ = [
        ("frame", FrameHeader),
        ("keyframe_index", ctypes.c_uint64),
        ("reward", ctypes.c_float),
        ("keypoints", ctypes.c_uint32),
        ("inliers", ctypes.c_uint32),
        ("_reserved", ctypes.c_uint32),
    ]


class Telemetry(ctypes.Structure):
    @staticmethod
    def type_name():
        return "vantage::Telemetry"

    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("clock_domain", ctypes.c_uint32),
        ("tick", ctypes.c_uint64),
        ("timestamp_ns", ctypes.c_uint64),
        ("frame_sequence", ctypes.c_uint64),
        ("action_sequence", ctypes.c_uint64),
        ("rewarded_action", ctypes.c_uint64),
        ("primitive", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("reward", ctypes.c_float),
        ("keypoints", ctypes.c_uint32),
        ("inliers", ctypes.c_uint32),
        ("_reserved", ctypes.c_uint32),
        ("stage_ns", ctypes.c_uint64 * 5),
        ("deadline_misses", ctypes.c_uint64),
        ("keyframes", ctypes.c_uint64),
        ("rejected_frames", ctypes.c_uint64),
        ("stale_ticks", ctypes.c_uint64),
    ]


ALL_TYPES = [Pose, Intrinsics, FrameHeader, Action, StepResult, ControlRequest, ControlReply,
             KeyframeHeader, Telemetry]


def intrinsics_from_hfov(width, height, hfov_rad):
    """Pinhole intrinsics with pixel centres at integers, as `Intrinsics::from_hfov`."""
    import math

    fx = (width / 2.0) / math.tan(hfov_rad / 2.0)
    return Intrinsics(fx, fx, (width - 1) / 2.0, (height - 1) / 2.0)


def frame_layout(width, height, with_depth):
    """(payload bytes, depth offset), as `wire::frame_layout` in Rust."""
    colour = width * height * 3
    if not with_depth:
        return colour, 0
    depth_offset = colour + (colour % 2)
    return depth_offset + width * height * 2, depth_offset


def layout():
    """Size, alignment, type name and field offsets of every wire type."""
    out = {}
    for ty in ALL_TYPES:
        out[ty.__name__] = {
            "type_name": ty.type_name(),
            "size": ctypes.sizeof(ty),
            "align": ctypes.alignment(ty),
            "fields": {name: getattr(ty, name).offset for name, _ in ty._fields_},
        }
    return out


if __name__ == "__main__":
    if "--layout" in sys.argv:
        json.dump(layout(), sys.stdout, indent=1, sort_keys=True)
        print()
    else:
        print(__doc__)
