"""Habitat <-> our pose conventions on hand-made poses."""

import math
import unittest

from vantage_bridge.conventions import (
    habitat_from_ours, ours_from_habitat, quat_rotate, yaw_quat,
)


def close(a, b, tol=1e-6):
    return all(abs(x - y) < tol for x, y in zip(a, b))


def wxyz(q):
    x, y, z, w = q
    return (w, x, y, z)


class Conventions(unittest.TestCase):
    def test_identity_habitat_camera_looks_down_minus_z(self):
        t, q = ours_from_habitat((1.0, 1.5, -2.0), (1.0, 0.0, 0.0, 0.0))
        self.assertEqual(t, (1.0, 1.5, -2.0))
        # our z (forward) is Habitat's -z, our y (down) is world -y, x stays right
        self.assertTrue(close(quat_rotate(q, (0, 0, 1)), (0, 0, -1)))
        self.assertTrue(close(quat_rotate(q, (0, 1, 0)), (0, -1, 0)))
        self.assertTrue(close(quat_rotate(q, (1, 0, 0)), (1, 0, 0)))

    def test_turned_left_90_degrees_looks_down_minus_x(self):
        _, q = ours_from_habitat((0, 0, 0), wxyz(yaw_quat(math.pi / 2)))
        self.assertTrue(close(quat_rotate(q, (0, 0, 1)), (-1, 0, 0)))
        self.assertTrue(close(quat_rotate(q, (1, 0, 0)), (0, 0, -1)))
        self.assertTrue(close(quat_rotate(q, (0, 1, 0)), (0, -1, 0)))

    def test_pitched_down_camera(self):
        # Habitat camera pitched 30 degrees down (about its x axis, negative angle)
        a = -math.radians(30) / 2
        _, q = ours_from_habitat((0, 0, 0), (math.cos(a), math.sin(a), 0.0, 0.0))
        f = quat_rotate(q, (0, 0, 1))
        self.assertTrue(close(f, (0, -math.sin(math.radians(30)), -math.cos(math.radians(30)))))

    def test_round_trip(self):
        hq = (0.8, 0.1, -0.5, 0.3)
        n = math.sqrt(sum(c * c for c in hq))
        hq = tuple(c / n for c in hq)
        t, q = ours_from_habitat((0.5, 1.0, 2.0), hq)
        t2, hq2 = habitat_from_ours(t, q)
        self.assertTrue(close(t2, (0.5, 1.0, 2.0)))
        # q and -q are the same rotation
        self.assertTrue(close(hq2, hq) or close(hq2, tuple(-c for c in hq)))

    def test_degenerate_quaternion_is_refused(self):
        with self.assertRaises(ValueError):
            ours_from_habitat((0, 0, 0), (0.0, 0.0, 0.0, 0.0))


class HabitatSensorPose(unittest.TestCase):
    """`habitat.sensor_pose`, the navigable views' pose (importable without Habitat-Sim)."""

    def test_sensor_above_the_agent_looking_along_its_heading(self):
        from vantage_bridge.habitat import sensor_pose

        t, q = sensor_pose((2.0, 0.1, -1.0), 0.0, 1.5)
        self.assertTrue(close(t, (2.0, 1.6, -1.0)))
        self.assertTrue(close(quat_rotate(q, (0, 0, 1)), (0, 0, -1)))
        self.assertTrue(close(quat_rotate(q, (0, 1, 0)), (0, -1, 0)))
        # turned left a quarter: looks down -x, as the agent after turn_left ×9
        _, q = sensor_pose((0.0, 0.0, 0.0), math.pi / 2, 1.5)
        self.assertTrue(close(quat_rotate(q, (0, 0, 1)), (-1, 0, 0)))
        self.assertTrue(close(quat_rotate(q, (1, 0, 0)), (0, 0, -1)))


if __name__ == "__main__":
    unittest.main()
