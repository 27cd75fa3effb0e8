"""Habitat-Sim behind the bridge's simulator interface (`sims.py`).

Habitat-Sim installs with conda (`conda install habitat-sim -c conda-forge -c aihabitat`,
Python 3.9) and renders on a GPU; it cannot be installed on the CI machine, so this layer is
kept thin: configuration, the action map and the pose conversion (`conventions.py`, which
is tested here on hand-made poses).
"""

import math

import numpy as np

from . import wire
from .conventions import habitat_from_ours, ours_from_habitat, quat_rotate
from .services import BridgeError

# our primitive -> Habitat's action name (registered in the agent config below)
ACTIONS = {
    wire.MOVE_FORWARD: "move_forward",
    wire.TURN_LEFT: "turn_left",
    wire.TURN_RIGHT: "turn_right",
}


def sensor_pose(agent_position, yaw_rad, camera_height_m):
    """Our camera pose (translation, rotation_xyzw) of the sensor of an agent standing at
    `agent_position` (Habitat's world), turned by `yaw_rad` about +y (left-handed turns are
    positive, as `turn_left`): the sensor sits `camera_height_m` above, unrotated."""
    w, y = math.cos(yaw_rad / 2.0), math.sin(yaw_rad / 2.0)
    sensor = np.asarray(agent_position, dtype=np.float64) + np.array([0.0, camera_height_m, 0.0])
    return ours_from_habitat(sensor, (w, 0.0, y, 0.0))


class HabitatSim:
    def __init__(self, scene, width=256, height=256, hfov_deg=90.0,
                 forward_m=0.25, turn_deg=10.0, camera_height_m=1.5):
        try:
            import habitat_sim
        except ImportError as e:
            raise BridgeError(
                f"habitat_sim is not importable ({e}): install Habitat-Sim with conda "
                "(see the README, 'Habitat-Sim'), then run the bridge from that environment"
            ) from e
        self._hs = habitat_sim
        self.width, self.height = int(width), int(height)
        self.hfov_rad = math.radians(hfov_deg)
        backend = habitat_sim.SimulatorConfiguration()
        backend.scene_id = scene
        backend.enable_physics = False
        sensors = []
        for uuid, kind in (("rgb", habitat_sim.SensorType.COLOR),
                           ("depth", habitat_sim.SensorType.DEPTH)):
            s = habitat_sim.CameraSensorSpec()
            s.uuid = uuid
            s.sensor_type = kind
            s.resolution = [self.height, self.width]
            s.position = [0.0, camera_height_m, 0.0]
            s.hfov = hfov_deg
            sensors.append(s)
        agent = habitat_sim.agent.AgentConfiguration()
        agent.sensor_specifications = sensors
        agent.action_space = {
            "move_forward": habitat_sim.agent.ActionSpec(
                "move_forward", habitat_sim.agent.ActuationSpec(amount=forward_m)),
            "turn_left": habitat_sim.agent.ActionSpec(
                "turn_left", habitat_sim.agent.ActuationSpec(amount=turn_deg)),
            "turn_right": habitat_sim.agent.ActionSpec(
                "turn_right", habitat_sim.agent.ActuationSpec(amount=turn_deg)),
        }
        self.camera_height_m = camera_height_m
        self.sim = habitat_sim.Simulator(habitat_sim.Configuration(backend, [agent]))
        self.agent = self.sim.initialize_agent(0)
        self._obs = None

    def reset(self, seed):
        self.sim.seed(int(seed))
        state = self._hs.AgentState()
        state.position = self.sim.pathfinder.get_random_navigable_point()
        yaw = np.random.default_rng(seed).uniform(-math.pi, math.pi)
        state.rotation = self._hs.utils.common.quat_from_angle_axis(yaw, np.array([0.0, 1.0, 0.0]))
        self.agent.set_state(state)
        self._obs = self.sim.get_sensor_observations()

    def step(self, primitive):
        name = ACTIONS.get(primitive)
        if name is None:  # STOP
            self._obs = self.sim.get_sensor_observations()
            return False
        self._obs = self.sim.step(name)
        return bool(self._obs.get("collided", False))

    def observe(self):
        if self._obs is None:
            self._obs = self.sim.get_sensor_observations()
        rgb = np.ascontiguousarray(self._obs["rgb"][..., :3], dtype=np.uint8)
        depth = np.asarray(self._obs["depth"], dtype=np.float32)
        s = self.agent.get_state().sensor_states["rgb"]
        q = s.rotation  # numpy-quaternion: w, x, y, z
        t, r = ours_from_habitat(s.position, (q.w, q.x, q.y, q.z))
        return rgb, depth, t, r

    def navigable_pose(self, seed):
        """A navigable point from Habitat's pathfinder (seeded) with a uniform heading: the
        sensor's pose there, in our convention; the agent does not move."""
        self.sim.pathfinder.seed(int(seed))
        position = self.sim.pathfinder.get_random_navigable_point()
        yaw = np.random.default_rng(seed).uniform(-math.pi, math.pi)
        return sensor_pose(position, yaw, self.camera_height_m)

    def render_at(self, translation, rotation_xyzw):
        """The sensors' view from our camera pose: the agent is placed so that its sensor
        (at `camera_height_m` above the agent's origin, no relative rotation) sits at the
        pose, observed, then put back."""
        saved = self.agent.get_state()
        position, (w, x, y, z) = habitat_from_ours(translation, rotation_xyzw)
        offset = quat_rotate((x, y, z, w), (0.0, self.camera_height_m, 0.0))
        state = self._hs.AgentState()
        state.position = np.array(position) - np.array(offset)
        state.rotation = np.quaternion(w, x, y, z)
        self.agent.set_state(state, reset_sensors=True)
        obs = self.sim.get_sensor_observations()
        self.agent.set_state(saved, reset_sensors=True)
        rgb = np.ascontiguousarray(obs["rgb"][..., :3], dtype=np.uint8)
        return rgb, np.asarray(obs["depth"], dtype=np.float32)
