"""The stand-in simulator and the bridge over iceoryx2 `local` services in one process:
frames carry the simulator's pixels and pose, actions move it, bad actions are rejected
with the reason, and a service with other types is a clear error."""

import ctypes
import math
import os
import unittest
import uuid

import numpy as np

from vantage_bridge import wire
from vantage_bridge.conventions import quat_mul, yaw_quat
from vantage_bridge.sims import StandInSim

try:
    import iceoryx2 as iox
except ImportError:  # the Rust test runs these from the venv that has it
    iox = None


class StandIn(unittest.TestCase):
    def test_renders_depth_in_range_and_moves_like_habitat(self):
        sim = StandInSim(32, 24)
        sim.reset(3)
        rgb, depth, t, q = sim.observe()
        self.assertEqual(rgb.shape, (24, 32, 3))
        self.assertEqual(rgb.dtype, np.uint8)
        self.assertTrue((depth > 0).all() and (depth < 7).all())
        x, z = sim.x, sim.z
        yaw = sim.yaw
        self.assertFalse(sim.step(wire.MOVE_FORWARD) and math.hypot(x, z) < 2.0)
        sim.reset(3)
        sim.step(wire.TURN_LEFT)
        self.assertAlmostEqual(sim.yaw, yaw + math.radians(10), places=6)
        # walking into the wall stops with a collision
        collided = any(sim.step(wire.MOVE_FORWARD) for _ in range(40))
        self.assertTrue(collided)
        self.assertLessEqual(math.hypot(sim.x, sim.z), 2.8 + 1e-6)

    def test_render_at_the_agents_pose_is_its_view_and_moves_nothing(self):
        sim = StandInSim(32, 24)
        sim.reset(5)
        rgb, depth, t, q = sim.observe()
        again, again_depth = sim.render_at(t, q)
        self.assertTrue(np.array_equal(rgb, again) and np.array_equal(depth, again_depth))
        turned = quat_mul(yaw_quat(1.0), q)
        other, _ = sim.render_at(t, turned)
        self.assertFalse(np.array_equal(rgb, other))
        self.assertEqual(sim.pose(), (t, q))


@unittest.skipIf(iox is None, "iceoryx2 (Python) not installed")
class BridgeLocal(unittest.TestCase):
    def setUp(self):
        from vantage_bridge.bridge import Bridge
        from vantage_bridge.services import ServiceNames, open_services

        self.prefix = f"vantage-pytest/{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.sim = StandInSim(16, 12)
        self.bridge = Bridge(self.sim, prefix=self.prefix, lock_step=True,
                             service_type=iox.ServiceType.Local)
        frames, actions, results, control, replies, views = open_services(
            self.bridge.node, ServiceNames(self.prefix))
        self.frames = frames.subscriber_builder().create()
        self.actions = actions.publisher_builder().create()
        self.results = results.subscriber_builder().create()
        self.control = control.publisher_builder().create()
        self.replies = replies.subscriber_builder().create()
        self.views = views.subscriber_builder().create()

    def request(self, kind, request_id, seed=0, pose=None, version=wire.PROTOCOL_VERSION):
        r = wire.ControlRequest()
        r.protocol_version = version
        r.kind = kind
        r.request_id = request_id
        r.seed = seed
        t, q = pose if pose is not None else ((0.0, 1.5, 0.0), (0.0, 0.0, 0.0, 1.0))
        r.world_from_camera.translation_m[:] = list(t)
        r.world_from_camera.rotation_xyzw[:] = list(q)
        self.control.send_copy(r)
        self.bridge.poll_control()
        s = self.replies.receive()
        self.assertIsNotNone(s, "a reply")
        return wire.ControlReply.from_buffer_copy(s.payload().contents)

    def frame(self):
        s = self.frames.receive()
        self.assertIsNotNone(s, "a frame was published")
        h = wire.FrameHeader.from_buffer_copy(s.user_header().contents)
        payload = bytes(s.payload().as_memory_view())
        return h, payload

    def send(self, primitive, seq, on_frame, version=wire.PROTOCOL_VERSION):
        a = wire.Action()
        a.protocol_version = version
        a.primitive = primitive
        a.sequence = seq
        a.decided_on_frame = on_frame
        self.actions.send_copy(a)

    def test_each_frame_raises_the_frame_event(self):
        from vantage_bridge.services import ServiceNames, open_frame_event

        listener = open_frame_event(self.bridge.node, ServiceNames(self.prefix)) \
            .listener_builder().create()
        self.assertEqual(len(listener.try_wait()), 0)
        self.bridge.new_episode(2)
        self.assertEqual(len(listener.try_wait()), 1, "the episode's first frame")
        self.bridge.publish_frame(0)
        self.bridge.publish_frame(0)
        self.assertGreaterEqual(len(listener.try_wait()), 1, "two more frames")
        self.assertIsNotNone(self.frame())

    def test_frames_and_actions(self):
        self.bridge.new_episode(5)
        h, payload = self.frame()
        self.assertEqual((h.width, h.height, h.sequence, h.answers_action), (16, 12, 1, 0))
        rgb, depth, t, q = self.sim.observe()
        self.assertEqual(payload[: rgb.nbytes], rgb.tobytes())
        mm = np.frombuffer(payload, dtype=np.uint16, offset=h.depth_offset, count=16 * 12)
        self.assertTrue(np.allclose(mm / 1000.0, depth.ravel(), atol=6e-4))
        self.assertTrue(np.allclose(list(h.world_from_camera.translation_m), t, atol=1e-6))
        self.send(wire.TURN_LEFT, 1, 1)
        self.assertEqual(self.bridge.poll(), 1)
        h2, _ = self.frame()
        self.assertEqual((h2.sequence, h2.answers_action), (2, 1))
        r = wire.StepResult.from_buffer_copy(self.results.receive().payload().contents)
        self.assertEqual((r.action_sequence, r.motion_state), (1, wire.MOTION_DONE))

    def test_other_protocol_version_is_rejected(self):
        self.bridge.new_episode(0)
        self.frame()
        self.send(wire.MOVE_FORWARD, 1, 1, version=wire.PROTOCOL_VERSION + 1)
        self.assertEqual(self.bridge.poll(), 0)
        r = wire.StepResult.from_buffer_copy(self.results.receive().payload().contents)
        self.assertEqual(r.motion_state, wire.MOTION_REJECTED)
        self.assertEqual(self.bridge.stats["rejected"], 1)

    def test_control_new_episode_and_views_at_poses(self):
        r = self.request(wire.CONTROL_NEW_EPISODE, 10, seed=5)
        self.assertEqual((r.status, r.request_id, r.episode_id, r.frame_sequence),
                         (wire.CONTROL_DONE, 10, 1, 1))
        h, _ = self.frame()
        self.assertEqual((h.sequence, h.episode_id, h.answers_action), (1, 1, 0))
        # a repeated request is answered again without a second reset
        again = self.request(wire.CONTROL_NEW_EPISODE, 10, seed=5)
        self.assertEqual((again.episode_id, again.frame_sequence), (1, 1))
        self.assertIsNone(self.frames.receive())
        rgb, depth, t, q = self.sim.observe()
        v = self.request(wire.CONTROL_RENDER_AT_POSE, 11, pose=(t, q))
        self.assertEqual((v.status, v.frame_sequence), (wire.CONTROL_DONE, 1))
        s = self.views.receive()
        vh = wire.FrameHeader.from_buffer_copy(s.user_header().contents)
        self.assertEqual(bytes(s.payload().as_memory_view())[: rgb.nbytes], rgb.tobytes())
        self.assertEqual(vh.sequence, 1)
        self.assertTrue(np.allclose(list(vh.world_from_camera.rotation_xyzw), q, atol=1e-6))

    def test_control_views_at_seeded_navigable_poses(self):
        self.bridge.new_episode(4)
        self.frame()
        start = self.sim.pose()
        poses = []
        for request_id, seed in ((30, 8), (31, 8), (32, 9)):
            r = self.request(wire.CONTROL_RENDER_AT_NAVIGABLE_POSE, request_id, seed=seed)
            self.assertEqual(r.status, wire.CONTROL_DONE)
            s = self.views.receive()
            vh = wire.FrameHeader.from_buffer_copy(s.user_header().contents)
            self.assertEqual(vh.sequence, r.frame_sequence)
            t = tuple(vh.world_from_camera.translation_m)
            q = tuple(vh.world_from_camera.rotation_xyzw)
            # where the agent could stand, at camera height, and what the camera sees there
            self.assertAlmostEqual(t[1], 1.5, places=5)
            self.assertLess(math.hypot(t[0], t[2]), self.sim.ROOM_RADIUS_M - 1.0 + 1e-6)
            rgb, _ = self.sim.render_at(t, q)
            got = np.frombuffer(bytes(s.payload().as_memory_view())[: rgb.nbytes], np.uint8)
            self.assertGreater(np.mean(got == rgb.reshape(-1)), 0.99)
            poses.append((t, q))
        self.assertEqual(poses[0], poses[1], "the same seed draws the same pose")
        self.assertNotEqual(poses[0], poses[2])
        self.assertEqual(self.sim.pose(), start, "the agent did not move")
        self.assertIsNone(self.frames.receive(), "views are not frames")

    def test_a_new_episode_drops_the_old_episodes_queued_actions(self):
        self.bridge.new_episode(1)
        self.frame()
        self.send(wire.TURN_LEFT, 1, 1)
        r = self.request(wire.CONTROL_NEW_EPISODE, 20, seed=2)
        self.assertEqual(r.status, wire.CONTROL_DONE)
        self.assertEqual(self.bridge.poll(), 0, "the queued action was dropped")
        self.assertEqual(self.bridge.stats["actions"], 0)

    def test_control_refusals_say_why(self):
        bad = self.request(wire.CONTROL_RENDER_AT_POSE, 1,
                           pose=((0.0, 1.5, 0.0), (0.0, 0.0, 0.0, 2.0)))
        self.assertEqual(bad.status, wire.CONTROL_REFUSED)
        self.assertIn("unit quaternion", bytes(bad.reason).rstrip(b"\0").decode())
        old = self.request(wire.CONTROL_NEW_EPISODE, 2, version=wire.PROTOCOL_VERSION + 1)
        self.assertIn("protocol version", bytes(old.reason).rstrip(b"\0").decode())
        unknown = self.request(77, 3)
        self.assertEqual(unknown.status, wire.CONTROL_REFUSED)
        self.assertEqual(self.bridge.stats["control_refused"], 3)
        self.assertEqual(self.bridge.episode_id, 0, "nothing was reset")

    def test_a_service_with_other_types_is_a_clear_error(self):
        from vantage_bridge.services import BridgeError, _open

        class Other(ctypes.Structure):
            _fields_ = [("x", ctypes.c_uint64)]

            @staticmethod
            def type_name():
                return "not::Action"

        name = f"{self.prefix}/motion/actions"
        with self.assertRaises(BridgeError) as e:
            _open(name, lambda: self.bridge.node.service_builder(iox.ServiceName.new(name))
                  .publish_subscribe(Other))
        self.assertIn("same wire protocol", str(e.exception))


if __name__ == "__main__":
    unittest.main()
