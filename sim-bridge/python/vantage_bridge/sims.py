"""Simulators the bridge can serve, behind one small interface:

    width, height, hfov_rad         the frame size and field of view
    reset(seed)                     a seeded start pose
    step(primitive) -> collided     apply STOP / MOVE_FORWARD / TURN_LEFT / TURN_RIGHT
    observe() -> (rgb, depth_m, translation, rotation_xyzw)
        rgb: uint8 (height, width, 3), C-contiguous; depth_m: float32 (height, width) of
        z-depth in metres (0 = none); the pose is world_from_camera in our convention
        (OpenCV camera axes, y-up world).
    render_at(translation, rotation_xyzw) -> (rgb, depth_m)
        the view from another camera pose (our convention), without moving the agent:
        held-out views for evaluation.
    navigable_pose(seed) -> (translation, rotation_xyzw)
        a camera pose drawn with `seed` where the agent could stand (camera height, a
        uniform heading), without moving the agent: held-out views away from the start.

`StandInSim` renders with numpy and needs nothing else: it is what the tests run where
Habitat-Sim cannot be installed. `vantage_bridge.habitat.HabitatSim` wraps Habitat-Sim.
"""

import math

import numpy as np

from . import wire
from .conventions import X_180, quat_mul, quat_rotate, yaw_quat

# Habitat's defaults (design.md): move_forward 0.25 m, turns 10 degrees, camera 1.5 m.
FORWARD_M = 0.25
TURN_RAD = math.radians(10.0)
CAMERA_HEIGHT_M = 1.5


class StandInSim:
    """A round room (radius 3 m, walls 3 m high) with a striped, height-banded wall and a
    checkered floor and ceiling, rendered by ray casting in numpy. A forward step that
    would leave the room (less 0.2 m of radius) does not move and reports a collision."""

    ROOM_RADIUS_M = 3.0
    ROOM_HEIGHT_M = 3.0
    AGENT_RADIUS_M = 0.2

    def __init__(self, width=64, height=48, hfov_deg=90.0):
        self.width, self.height = int(width), int(height)
        self.hfov_rad = math.radians(hfov_deg)
        k = wire.intrinsics_from_hfov(self.width, self.height, self.hfov_rad)
        u = (np.arange(self.width, dtype=np.float64) - k.cx) / k.fx
        v = (np.arange(self.height, dtype=np.float64) - k.cy) / k.fy
        # camera-frame ray directions with z = 1 (OpenCV axes)
        self._u, self._v = np.meshgrid(u, v)
        self.reset(0)

    @classmethod
    def _draw(cls, seed):
        """(x, z, yaw): uniform by area within 1 m of the wall's inside, a uniform heading."""
        rng = np.random.default_rng(seed)
        r = (cls.ROOM_RADIUS_M - 1.0) * math.sqrt(rng.random())
        a = rng.random() * 2.0 * math.pi
        return r * math.cos(a), r * math.sin(a), (rng.random() * 2.0 - 1.0) * math.pi

    def reset(self, seed):
        self.x, self.z, self.yaw = self._draw(seed)

    def navigable_pose(self, seed):
        # another stream than reset's, so a seed's held-out view is not its start
        x, z, yaw = self._draw((int(seed) ^ 0x4E415649) & 0xFFFFFFFFFFFFFFFF)
        return (x, CAMERA_HEIGHT_M, z), quat_mul(yaw_quat(yaw), X_180)

    def step(self, primitive):
        if primitive == wire.TURN_LEFT:
            self.yaw += TURN_RAD
        elif primitive == wire.TURN_RIGHT:
            self.yaw -= TURN_RAD
        elif primitive == wire.MOVE_FORWARD:
            # yaw 0 looks along -z; positive yaw turns left (towards -x)
            nx = self.x - FORWARD_M * math.sin(self.yaw)
            nz = self.z - FORWARD_M * math.cos(self.yaw)
            if math.hypot(nx, nz) > self.ROOM_RADIUS_M - self.AGENT_RADIUS_M:
                return True
            self.x, self.z = nx, nz
        self.yaw = math.atan2(math.sin(self.yaw), math.cos(self.yaw))
        return False

    def pose(self):
        """(translation, rotation_xyzw): yaw about +y, then the camera's 180 degrees about x."""
        return (self.x, CAMERA_HEIGHT_M, self.z), quat_mul(yaw_quat(self.yaw), X_180)

    def observe(self):
        t, q = self.pose()
        rgb, depth = self.render_at(t, q)
        return rgb, depth, t, q

    def render_at(self, translation, rotation_xyzw):
        # world directions of the camera axes: x right, y down, z forward
        right = np.array(quat_rotate(rotation_xyzw, (1.0, 0.0, 0.0)))
        down = np.array(quat_rotate(rotation_xyzw, (0.0, 1.0, 0.0)))
        forward = np.array(quat_rotate(rotation_xyzw, (0.0, 0.0, 1.0)))
        d = (
            self._u[..., None] * right
            + self._v[..., None] * down
            + forward
        )  # (h, w, 3), z-component along the optical axis is 1
        ox, oy, oz = (float(c) for c in translation)
        dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
        # wall: |(ox, oz) + t (dx, dz)| = R
        a = dx * dx + dz * dz
        b = 2.0 * (ox * dx + oz * dz)
        cc = ox * ox + oz * oz - self.ROOM_RADIUS_M ** 2
        t_wall = (-b + np.sqrt(np.maximum(b * b - 4 * a * cc, 0.0))) / np.maximum(2 * a, 1e-12)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = np.where(dy < 0, -oy / dy, np.inf)
            t_ceil = np.where(dy > 0, (self.ROOM_HEIGHT_M - oy) / dy, np.inf)
        t = np.minimum(t_wall, np.minimum(t_floor, t_ceil))
        px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
        rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        on_wall = t_wall <= np.minimum(t_floor, t_ceil)
        theta = np.arctan2(pz, px)
        stripe = (np.floor(theta / (2 * math.pi) * 36) % 2).astype(np.float64)
        band = np.floor(py / 0.5) % 3
        checker = ((np.floor(px / 0.5) + np.floor(pz / 0.5)) % 2).astype(np.float64)
        wall = np.stack([90 + 120 * stripe, 60 + 50 * band, 200 - 100 * stripe], axis=-1)
        flat = np.stack(
            [60 + 140 * checker, 60 + 140 * checker, np.where(py > 1.0, 220.0, 90.0)],
            axis=-1,
        )
        rgb[...] = np.where(on_wall[..., None], wall, flat).astype(np.uint8)
        depth = t.astype(np.float32)  # t is z-depth: the ray's forward component is 1
        return rgb, depth
