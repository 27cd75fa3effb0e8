"""The iceoryx2 services one camera source and one runtime share, opened with exactly the
settings of `vantage_sim_bridge::wire` (payload and header types, alignment, buffers,
history, port counts): iceoryx2 refuses to connect two sides that disagree, and
`open_services` turns that refusal into an error that says what to do.

Needs the `iceoryx2` package from PyPI at the Rust crate's version, 0.10.0 (one wheel:
CPython >= 3.8 abi3, manylinux_2_34 x86_64, with `flatbuffers`; on aarch64 there is no
wheel, so it must be built from the iceoryx2 sources with maturin).
"""

import ctypes

from . import wire

ICEORYX2_VERSION = "0.10.0"

# as in wire.rs
PAYLOAD_ALIGNMENT_BYTES = 8
FRAME_BUFFER = 4
CONTROL_BUFFER = 16


class BridgeError(RuntimeError):
    """A set-up or protocol problem, with what to do about it."""


def iceoryx2():
    try:
        import iceoryx2 as iox
    except ImportError as e:
        raise BridgeError(
            f"the Python package iceoryx2=={ICEORYX2_VERSION} is not installed ({e}); "
            "run scripts/install-deps (it makes the venv .venv-bridge), or "
            f"pip install 'iceoryx2=={ICEORYX2_VERSION}' flatbuffers numpy"
        ) from e
    return iox


class ServiceNames:
    """As `ServiceNames::with_prefix` in Rust."""

    def __init__(self, prefix="vantage"):
        self.frames = f"{prefix}/camera/frames"
        self.frame_event = f"{prefix}/camera/frame_event"
        self.actions = f"{prefix}/motion/actions"
        self.step_results = f"{prefix}/motion/step_results"
        self.control = f"{prefix}/sim/control"
        self.control_replies = f"{prefix}/sim/control_replies"
        self.views = f"{prefix}/sim/views"


def _open(name, build):
    iox = iceoryx2()
    try:
        return build().open_or_create()
    except iox.PublishSubscribeOpenOrCreateError as e:
        raise BridgeError(
            f"cannot open service {name!r}: {e!r}. It exists with other payload types or "
            "settings: the runtime and this bridge must speak the same wire protocol "
            f"(this bridge: version {wire.PROTOCOL_VERSION}, iceoryx2 {ICEORYX2_VERSION}); "
            "update one of them, or stop the process that holds the old service"
        ) from e


def _frame_service(node, name):
    iox = iceoryx2()
    return _open(
        name,
        lambda: node.service_builder(iox.ServiceName.new(name))
        .publish_subscribe(iox.Slice[ctypes.c_uint8])
        .user_header(wire.FrameHeader)
        .payload_alignment(iox.Alignment.new(PAYLOAD_ALIGNMENT_BYTES))
        .enable_safe_overflow(True)
        .subscriber_max_buffer_size(FRAME_BUFFER)
        .history_size(1)
        .max_publishers(2)
        .max_subscribers(8),
    )


def open_frame_event(node, names):
    """The event raised after each frame (as `open_frame_event` in Rust): the runtime's tick
    waits on it, so it starts when the frame lands."""
    iox = iceoryx2()
    try:
        return (
            node.service_builder(iox.ServiceName.new(names.frame_event))
            .event()
            .max_notifiers(2)
            .max_listeners(8)
            .open_or_create()
        )
    except iox.EventOpenOrCreateError as e:
        raise BridgeError(
            f"cannot open event service {names.frame_event!r}: {e!r}; the runtime and this "
            f"bridge must agree on its settings (iceoryx2 {ICEORYX2_VERSION})"
        ) from e


def open_services(node, names):
    """(frames, actions, step_results, control, control_replies, views) port factories."""
    iox = iceoryx2()

    def svc(name):
        return node.service_builder(iox.ServiceName.new(name))

    def control(name, ty):
        return _open(
            name,
            lambda: svc(name)
            .publish_subscribe(ty)
            .enable_safe_overflow(True)
            .subscriber_max_buffer_size(CONTROL_BUFFER)
            .history_size(0)
            .max_publishers(2)
            .max_subscribers(8),
        )

    return (
        _frame_service(node, names.frames),
        control(names.actions, wire.Action),
        control(names.step_results, wire.StepResult),
        control(names.control, wire.ControlRequest),
        control(names.control_replies, wire.ControlReply),
        _frame_service(node, names.views),
    )
