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


_SCALARS = {"u8": ctypes.c_uint8, "u32": ctypes.c_uint32, "u64": ctypes.c_uint64,
            "f32": ctypes.c_float}


def wire_type(type_name, fields):
    """Class decorator: `_fields_` from "name:type" words (a type is a scalar above, a wire type
    defined before, or either with `*N` for an array) and the Rust `#[type_name]`."""

    def ctype(spec):
        base, _, count = spec.partition("*")
        t = _SCALARS.get(base) or globals()[base]
        return t * int(count) if count else t

    def apply(cls):
        cls._fields_ = [(name, ctype(t)) for name, t in (w.split(":") for w in fields.split())]
        cls.type_name = staticmethod(lambda: type_name)
        return cls

    return apply


def wire_struct(type_name, fields):
    """A structure with nothing but its fields: `wire_type` applied to an empty class named
    as the Rust type."""
    return wire_type(type_name, fields)(
        type(type_name.rsplit("::", 1)[-1], (ctypes.Structure,), {}))


@wire_type("vantage::Pose", "translation_m:f32*3 rotation_xyzw:f32*4")
class Pose(ctypes.Structure):
    """world_from_camera: p_world = R * p_camera + t; OpenCV camera axes, y-up world."""


Intrinsics = wire_struct("vantage::Intrinsics", "fx:f32 fy:f32 cx:f32 cy:f32")


FrameHeader = wire_struct("vantage::FrameHeader", """
    protocol_version:u32 clock_domain:u32 sequence:u64 capture_timestamp_ns:u64
    answers_action:u64 episode_id:u64 world_from_camera:Pose pose_quality:u32
    intrinsics:Intrinsics width:u32 height:u32 pixel_format:u32 depth_format:u32
    depth_offset:u32""")


Action = wire_struct("vantage::Action", """
    protocol_version:u32 primitive:u32 sequence:u64 timestamp_ns:u64 decided_on_frame:u64
    time_to_live_ns:u64""")


StepResult = wire_struct("vantage::StepResult", """
    protocol_version:u32 motion_state:u32 action_sequence:u64 frame_sequence:u64
    episode_id:u64 timestamp_ns:u64 collided:u8 reset:u8 _reserved:u8*6""")


CONTROL_NEW_EPISODE, CONTROL_RENDER_AT_POSE, CONTROL_RENDER_AT_NAVIGABLE_POSE = 1, 2, 3
CONTROL_DONE, CONTROL_REFUSED = 0, 1
CONTROL_REASON_BYTES = 112


@wire_type("vantage::ControlRequest", """
    protocol_version:u32 kind:u32 request_id:u64 seed:u64 world_from_camera:Pose
    _reserved:u8*4""")
class ControlRequest(ctypes.Structure):
    """Driver -> bridge: a new episode (seed) or a view at a pose (world_from_camera)."""


@wire_type("vantage::ControlReply", f"""
    protocol_version:u32 status:u32 request_id:u64 episode_id:u64 frame_sequence:u64
    reason:u8*{CONTROL_REASON_BYTES}""")
class ControlReply(ctypes.Structure):
    def set_reason(self, text):
        """UTF-8, cut at a character boundary to fit, NUL-padded."""
        data = text.encode("utf-8")[:CONTROL_REASON_BYTES]
        data = data.decode("utf-8", errors="ignore").encode("utf-8")
        ctypes.memset(self.reason, 0, CONTROL_REASON_BYTES)
        ctypes.memmove(self.reason, data, len(data))


KeyframeHeader = wire_struct("vantage::KeyframeHeader", """
    frame:FrameHeader keyframe_index:u64 reward:f32 keypoints:u32 inliers:u32
    _reserved:u32""")


Telemetry = wire_struct("vantage::Telemetry", """
    protocol_version:u32 clock_domain:u32 tick:u64 timestamp_ns:u64 frame_sequence:u64
    action_sequence:u64 rewarded_action:u64 primitive:u32 flags:u32 reward:f32
    keypoints:u32 inliers:u32 _reserved:u32 stage_ns:u64*5 deadline_misses:u64
    keyframes:u64 rejected_frames:u64 stale_ticks:u64""")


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
