"""The bridge: publishes a simulator's observations as wire frames and executes the
runtime's actions, over the same iceoryx2 services as the Rust `BridgeServer`.

Lock-step: every accepted action is executed whole and answered with one frame (then its
step result); the first frame of an episode answers no action. Real-time: frames go out
at a fixed rate and each action is executed whole as it arrives (Habitat's actions are
discrete), answered by a step result. Frames are written into loaned shared-memory
slices with one `memmove` per plane, never element by element.

Control requests (`<prefix>/sim/control`, as the Rust `BridgeServer` answers them): a new
seeded episode, or the view at a pose (given, or a seeded navigable one), published on
`<prefix>/sim/views` without moving the agent. Evaluation and training drive a bridge in
another process with them.
"""

import math

import ctypes
import sys
import time

import numpy as np

from . import wire
from .services import BridgeError, ServiceNames, iceoryx2, open_frame_event, open_services

PRIMITIVES = {wire.STOP, wire.MOVE_FORWARD, wire.TURN_LEFT, wire.TURN_RIGHT}
# lock-step frames carry virtual time: 100 ms per step, as the Rust lock-step drivers use
STEP_NS = 100_000_000


def _received(subscriber, ty):
    """Copies of every pending message, each sample released before the next is taken."""
    while True:
        sample = subscriber.receive()
        if sample is None:
            return
        message = ty.from_buffer_copy(sample.payload().contents)
        del sample
        yield message


class Bridge:
    def __init__(self, sim, prefix="vantage", lock_step=True, with_depth=True,
                 service_type=None, watermark=False):
        iox = iceoryx2()
        self.sim = sim
        self.lock_step = lock_step
        self.with_depth = with_depth
        # test aid: the frame's sequence in the first 8 colour bytes and, as millimetres,
        # in the first depth sample, so a reader can check both planes arrived intact
        self.watermark = watermark
        self.node = iox.NodeBuilder.new().create(
            service_type if service_type is not None else iox.ServiceType.Ipc
        )
        names = ServiceNames(prefix)
        frames, actions, results, control, replies, views = open_services(self.node, names)
        # raised after each camera frame: the runtime's tick starts when the frame lands
        self.frame_event = open_frame_event(self.node, names).notifier_builder().create()
        self.frame_len, self.depth_offset = wire.frame_layout(sim.width, sim.height, with_depth)
        self.publisher = (
            frames.publisher_builder()
            .initial_max_slice_len(self.frame_len)
            .allocation_strategy(iox.AllocationStrategy.Static)
            .create()
        )
        self.actions = actions.subscriber_builder().create()
        self.results = results.publisher_builder().create()
        self.control = control.subscriber_builder().create()
        self.replies = replies.publisher_builder().create()
        self.views = (
            views.publisher_builder()
            .initial_max_slice_len(self.frame_len)
            .allocation_strategy(iox.AllocationStrategy.Static)
            .create()
        )
        self.view_sequence = 0
        # a repeated request (the driver re-sends until answered) gets the last reply again
        # instead of a second reset or render
        self.last_reply = None
        self.intrinsics = wire.intrinsics_from_hfov(sim.width, sim.height, sim.hfov_rad)
        self.sequence = 0
        self.episode_id = 0
        self.last_answered = 0
        self.virtual_ns = 0
        self.stats = {"frames": 0, "actions": 0, "rejected": 0, "collisions": 0,
                      "control": 0, "control_refused": 0}

    def now_ns(self):
        return self.virtual_ns if self.lock_step else time.monotonic_ns()

    def new_episode(self, seed):
        # actions still queued belong to the old episode: dropped, as the Rust server does;
        # the new one may come from another driver whose action sequence starts again at 1
        for _ in _received(self.actions, wire.Action):
            pass
        self.last_answered = 0
        self.sim.reset(seed)
        self.episode_id += 1
        self.publish_frame(0)

    def publish_frame(self, answers_action):
        rgb, depth_m, translation, rotation = self.sim.observe()
        self.sequence += 1
        self._publish(self.publisher, self.sequence, answers_action, rgb, depth_m,
                      translation, rotation, self.watermark)
        self.frame_event.notify()
        self.stats["frames"] += 1
        return self.sequence

    def publish_view(self, translation, rotation):
        """The view at a pose on the view service (the agent stays); its sequence."""
        rgb, depth_m = self.sim.render_at(translation, rotation)
        self.view_sequence += 1
        self._publish(self.views, self.view_sequence, 0, rgb, depth_m, translation, rotation,
                      False)
        return self.view_sequence

    def _publish(self, publisher, sequence, answers_action, rgb, depth_m, translation,
                 rotation, watermark):
        w, h = self.sim.width, self.sim.height
        if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
            raise BridgeError(f"simulator returned rgb {rgb.shape} {rgb.dtype}; expected ({h}, {w}, 3) uint8")
        rgb = np.ascontiguousarray(rgb)
        sample = publisher.loan_slice_uninit(self.frame_len)
        base = sample.payload_ptr
        ctypes.memmove(base, rgb.ctypes.data, rgb.nbytes)
        if self.with_depth:
            mm = np.asarray(depth_m, dtype=np.float32) * 1000.0
            # beyond the u16 range or not finite: no depth (0)
            mm = np.where(np.isfinite(mm) & (mm > 0) & (mm < 65535.5), np.rint(mm), 0)
            depth_mm = np.ascontiguousarray(mm.astype(np.uint16))
            if watermark:
                depth_mm.flat[0] = 1 + sequence % 60000
            ctypes.memmove(base + self.depth_offset, depth_mm.ctypes.data, depth_mm.nbytes)
        if watermark:
            ctypes.memmove(base, ctypes.byref(ctypes.c_uint64(sequence)), 8)
        hdr = sample.user_header().contents
        hdr.protocol_version = wire.PROTOCOL_VERSION
        hdr.clock_domain = wire.CLOCK_VIRTUAL if self.lock_step else wire.CLOCK_MONOTONIC
        hdr.sequence = sequence
        hdr.capture_timestamp_ns = self.now_ns()
        hdr.answers_action = answers_action
        hdr.episode_id = self.episode_id
        hdr.world_from_camera.translation_m[:] = [float(c) for c in translation]
        hdr.world_from_camera.rotation_xyzw[:] = [float(c) for c in rotation]
        hdr.pose_quality = wire.POSE_GROUND_TRUTH
        hdr.intrinsics = self.intrinsics
        hdr.width, hdr.height = w, h
        hdr.pixel_format = wire.PIXEL_RGB8
        hdr.depth_format = wire.DEPTH_U16_MM if self.with_depth else wire.DEPTH_NONE
        hdr.depth_offset = self.depth_offset
        sample.assume_init().send()

    def publish_result(self, action, state, collided, frame_sequence=None):
        r = wire.StepResult()
        r.protocol_version = wire.PROTOCOL_VERSION
        r.motion_state = state
        r.action_sequence = action.sequence
        r.frame_sequence = self.sequence if frame_sequence is None else frame_sequence
        r.episode_id = self.episode_id
        r.timestamp_ns = self.now_ns()
        r.collided = 1 if collided else 0
        self.results.send_copy(r)

    def _reject(self, action, reason):
        print(f"vantage_bridge: rejected action {action.sequence}: {reason}", file=sys.stderr)
        self.stats["rejected"] += 1
        self.publish_result(action, wire.MOTION_REJECTED, False)

    def accept(self, action):
        """The primitive of a valid action, or None (answered `Rejected`)."""
        if action.protocol_version != wire.PROTOCOL_VERSION:
            self._reject(action, (
                f"the runtime speaks wire protocol {action.protocol_version}, this bridge "
                f"{wire.PROTOCOL_VERSION}: update vantage_bridge or the runtime so they match"))
            return None
        if action.primitive not in PRIMITIVES:
            self._reject(action, f"unknown primitive {action.primitive}")
            return None
        if action.decided_on_frame > self.sequence:
            self._reject(action, f"decided on frame {action.decided_on_frame}, newest is {self.sequence}")
            return None
        if action.sequence <= self.last_answered:
            self._reject(action, f"stale (already at {self.last_answered})")
            return None
        self.last_answered = action.sequence
        self.stats["actions"] += 1
        return action.primitive

    def _control_reply(self, request, status=wire.CONTROL_DONE, frame_sequence=0, reason=""):
        r = wire.ControlReply()
        r.protocol_version = wire.PROTOCOL_VERSION
        r.status = status
        r.request_id = request.request_id
        r.episode_id = self.episode_id
        r.frame_sequence = frame_sequence
        r.set_reason(reason)
        return r

    def answer(self, request):
        """The reply to one control request (acting on it first); refusals say why."""
        def refuse(reason):
            print(f"vantage_bridge: refused control request {request.request_id}: {reason}",
                  file=sys.stderr)
            self.stats["control_refused"] += 1
            return self._control_reply(request, wire.CONTROL_REFUSED, reason=reason)

        if request.protocol_version != wire.PROTOCOL_VERSION:
            return refuse(
                f"protocol version {request.protocol_version} does not match ours "
                f"({wire.PROTOCOL_VERSION}); update vantage_bridge or the runtime")
        if request.kind == wire.CONTROL_NEW_EPISODE:
            self.new_episode(request.seed)
            self.stats["control"] += 1
            return self._control_reply(request, frame_sequence=self.sequence)
        if request.kind == wire.CONTROL_RENDER_AT_POSE:
            t = [float(c) for c in request.world_from_camera.translation_m]
            q = [float(c) for c in request.world_from_camera.rotation_xyzw]
            if not all(math.isfinite(c) for c in t + q):
                return refuse("pose contains NaN or infinity")
            norm = math.sqrt(sum(c * c for c in q))
            if abs(norm - 1.0) > wire.UNIT_QUATERNION_TOLERANCE:
                return refuse(f"pose rotation is not a unit quaternion (norm {norm:.4g}); "
                              "normalise it before asking")
            view = self.publish_view(t, q)
            self.stats["control"] += 1
            return self._control_reply(request, frame_sequence=view)
        if request.kind == wire.CONTROL_RENDER_AT_NAVIGABLE_POSE:
            t, q = self.sim.navigable_pose(request.seed)
            view = self.publish_view(t, q)
            self.stats["control"] += 1
            return self._control_reply(request, frame_sequence=view)
        return refuse(f"unknown control kind value {request.kind}; the peer speaks a newer "
                      "protocol or sent garbage")

    def poll_control(self):
        """Answers every pending control request; returns how many."""
        handled = 0
        for request in _received(self.control, wire.ControlRequest):
            last = self.last_reply
            if last is None or last.request_id != request.request_id:
                self.last_reply = self.answer(request)
            self.replies.send_copy(self.last_reply)
            handled += 1
        return handled

    def poll(self):
        """Executes every pending action; returns how many."""
        executed = 0
        for action in _received(self.actions, wire.Action):
            primitive = self.accept(action)
            if primitive is None:
                continue
            collided = bool(self.sim.step(primitive))
            self.stats["collisions"] += collided
            if self.lock_step:
                # the result first, then the frame that shows it: a loop that sees the
                # frame has the result too, so it never holds on an answered action
                self.virtual_ns += STEP_NS
                self.publish_result(action, wire.MOTION_DONE, collided, self.sequence + 1)
                self.publish_frame(action.sequence)
            else:
                self.publish_result(action, wire.MOTION_DONE, collided)
            executed += 1
        return executed

    def run(self, seed=0, max_seconds=None, rate_hz=10.0, max_actions=None):
        """Serves until interrupted, `max_seconds` pass, or `max_actions` are executed."""
        self.new_episode(seed)
        start = time.monotonic()
        period = 1.0 / rate_hz
        next_frame = start + period
        try:
            while True:
                self.poll_control()
                self.poll()
                now = time.monotonic()
                if max_seconds is not None and now - start > max_seconds:
                    break
                if max_actions is not None and self.stats["actions"] >= max_actions:
                    break
                if not self.lock_step and now >= next_frame:
                    self.publish_frame(self.last_answered)
                    next_frame += period
                time.sleep(0.0005)
        except KeyboardInterrupt:
            pass
        return self.stats
