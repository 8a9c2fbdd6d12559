"""The shared machinery of the three tasks: physics client, table, UR10, control loop, success rule."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pybullet as p

from lerobot_fire.envs.robot import UR10
from lerobot_fire.envs.rotations import quat_to_matrix, rotation_error

PHYSICS_DT = 0.01
ACTION_REPEAT = 10
CONTROL_DT = PHYSICS_DT * ACTION_REPEAT
FPS = round(1.0 / CONTROL_DT)
SUCCESS_HOLD_STEPS = 5
TABLE_TOP_Z = 0.625
WORKSPACE_CENTRE = (0.75, -0.15, 0.70)
ROBOT_BASE = (0.0, -0.15, TABLE_TOP_Z)
# The TCP's start orientation: tool pointing down, fingers closing along world x.
TOOL_DOWN = (1.0, 0.0, 0.0, 0.0)
ELBOW_UP_REST = (0.0, -2.2, -1.6, -0.9, 1.5708, 0.0)
HOLD_GAIN = 5.0  # 1/s, pulls axes that a task does not allow back to their reference

OBS_TYPES = ("state", "pixels_state")


@dataclass(frozen=True)
class TaskSpec:
    """The numbers that define one task (see TASKS.md)."""

    name: str
    horizon: int
    tool: str
    motion_axes: tuple[int, ...]  # indices into the twist (vx, vy, vz, wx, wy, wz) the action drives
    has_gripper: bool
    start_position: tuple[float, float, float]
    position_low: tuple[float, float, float]
    position_high: tuple[float, float, float]
    success_radius: float
    agent_pos_names: tuple[str, ...]
    environment_state_names: tuple[str, ...]
    instruction: str
    max_linear_speed: float = 0.25  # m/s at action 1
    max_angular_speed: float = 1.0  # rad/s at action 1
    action_names: tuple[str, ...] = field(default=())

    @property
    def action_dim(self) -> int:
        return len(self.motion_axes) + int(self.has_gripper)


@dataclass
class EnvSnapshot:
    """Everything needed to put an env back exactly where it was, physics and Python alike."""

    bullet_state: int
    step_count: int
    success_steps: int
    gripper_closed: bool
    rng_state: dict
    tcp_position: np.ndarray
    tcp_orientation: np.ndarray
    extra: dict


class FireTaskEnv(gym.Env):
    """Base class: a subclass builds its objects, randomizes them, and says what it observes."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array", "human"], "render_fps": FPS}
    spec_task: ClassVar[TaskSpec]
    _joint_cache: ClassVar[dict[str, list[float]]] = {}

    def __init__(
        self,
        render_mode: str | None = None,
        obs_type: str = "state",
        image_size: int = 96,
        render_size: tuple[int, int] = (240, 320),
        terminate_on_success: bool = False,
        reward_type: str = "sparse",
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported; use one of {self.metadata['render_modes']} or None."
            )
        if obs_type not in OBS_TYPES:
            raise ValueError(f"obs_type={obs_type!r} is not supported; use one of {OBS_TYPES}.")
        if reward_type not in ("sparse", "dense"):
            raise ValueError(f"reward_type={reward_type!r} is not supported; use 'sparse' or 'dense'.")
        self.task = self.spec_task
        self.render_mode = render_mode
        self.obs_type = obs_type
        self.image_size = int(image_size)
        self.render_size = tuple(render_size)
        self.terminate_on_success = terminate_on_success
        self.reward_type = reward_type

        spaces = {
            "agent_pos": gym.spaces.Box(-np.inf, np.inf, (len(self.task.agent_pos_names),), np.float64),
            "environment_state": gym.spaces.Box(
                -np.inf, np.inf, (len(self.task.environment_state_names),), np.float64
            ),
        }
        if obs_type == "pixels_state":
            spaces["pixels"] = gym.spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.task.action_dim,), np.float32)

        self.client = p.connect(p.GUI if render_mode == "human" else p.DIRECT)
        if render_mode == "human":
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=self.client)
            p.resetDebugVisualizerCamera(1.1, 90, -35, WORKSPACE_CENTRE, physicsClientId=self.client)
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        p.setTimeStep(PHYSICS_DT, physicsClientId=self.client)
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=self.client)
        self._build_table()
        self.robot = UR10(self.client, self.task.tool, ROBOT_BASE)
        for link in range(-1, p.getNumJoints(self.robot.body, physicsClientId=self.client)):
            p.setCollisionFilterPair(self.robot.body, self.pedestal, link, -1, 0, physicsClientId=self.client)
        self._start_q = self._start_joint_positions()
        self.robot.set_joint_positions(self._start_q)
        self._build_objects()
        self._initial_state = p.saveState(physicsClientId=self.client)

        self._tool_down_matrix = quat_to_matrix(TOOL_DOWN)
        self._scale = np.array([self.task.max_linear_speed] * 3 + [self.task.max_angular_speed] * 3)
        self._free_axes = np.zeros(6, dtype=bool)
        self._free_axes[list(self.task.motion_axes)] = True
        self._low = np.asarray(self.task.position_low)
        self._high = np.asarray(self.task.position_high)
        self._step_count = 0
        self._success_steps = 0
        self._gripper_closed = False
        self._tcp_position = np.zeros(3)
        self._tcp_orientation = np.array(TOOL_DOWN)
        self._last_wall = 0.0

    # -- subclass hooks ----------------------------------------------------------------------
    def _build_objects(self) -> None:
        raise NotImplementedError

    def _randomize_objects(self, rng: np.random.Generator) -> None:
        raise NotImplementedError

    def _observe_parts(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def task_distance(self) -> float:
        """The distance the success rule compares with the task's radius."""
        raise NotImplementedError

    def _extra_state(self) -> dict:
        return {}

    def _set_extra_state(self, extra: dict) -> None:
        pass

    # -- scene helpers -----------------------------------------------------------------------
    def _build_table(self) -> None:
        c = self.client
        half = (0.45, 0.55, 0.025)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=(0.82, 0.72, 0.58, 1), physicsClientId=c)
        self.table = p.createMultiBody(0, col, vis, (0.8, -0.15, TABLE_TOP_Z - half[2]), physicsClientId=c)
        ped = (0.1, 0.1, TABLE_TOP_Z / 2)
        pcol = p.createCollisionShape(p.GEOM_BOX, halfExtents=ped, physicsClientId=c)
        pvis = p.createVisualShape(p.GEOM_BOX, halfExtents=ped, rgbaColor=(0.3, 0.3, 0.32, 1), physicsClientId=c)
        self.pedestal = p.createMultiBody(
            0, pcol, pvis, (ROBOT_BASE[0], ROBOT_BASE[1], TABLE_TOP_Z / 2), physicsClientId=c
        )

    def _make_box(self, half_extents, mass, friction, color, position=(0, 0, 1)) -> int:
        c = self.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half_extents, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half_extents, rgbaColor=color, physicsClientId=c)
        body = p.createMultiBody(mass, col, vis, position, physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=c)
        return body

    def _start_joint_positions(self) -> list[float]:
        key = self.task.name
        if key not in FireTaskEnv._joint_cache:
            FireTaskEnv._joint_cache[key] = self.robot.solve_ik(self.task.start_position, TOOL_DOWN, ELBOW_UP_REST)
        return FireTaskEnv._joint_cache[key]

    # -- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        p.restoreState(stateId=self._initial_state, physicsClientId=self.client)
        self.robot.set_joint_positions(self._start_q)
        self._step_count = 0
        self._success_steps = 0
        self._gripper_closed = False
        self.robot.command_gripper(False)
        self._randomize_objects(self.np_random)
        self._last_wall = time.perf_counter()
        obs = self._observation()
        return obs, self._info()

    def step(self, action):
        action = self._validate_action(action)
        twist = self._twist_from_action(action)
        if self.task.has_gripper:
            self._gripper_closed = bool(action[-1] >= 0.0)
            self.robot.command_gripper(self._gripper_closed)
        robot, client = self.robot, self.client
        for _ in range(ACTION_REPEAT):
            robot.apply_twist(twist)
            p.stepSimulation(physicsClientId=client)
        self._step_count += 1
        obs = self._observation()
        distance = self.task_distance()
        self._success_steps = self._success_steps + 1 if distance < self.task.success_radius else 0
        info = self._info()
        if self.reward_type == "sparse":
            reward = float(info["is_success"])
        else:
            reward = -distance + float(info["is_success"])
        terminated = bool(self.terminate_on_success and info["is_success"])
        if self.render_mode == "human":
            self._pace_real_time()
        return obs, reward, terminated, False, info

    def render(self) -> np.ndarray:
        height, width = self.render_size
        return self._camera_image(width, height)

    def close(self) -> None:
        if getattr(self, "client", None) is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    # -- pieces of a step --------------------------------------------------------------------
    def _validate_action(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.task.action_dim,):
            raise ValueError(
                f"{self.task.name}: action has shape {a.shape}, expected ({self.task.action_dim},) "
                f"= {list(self.task.action_names)}."
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{self.task.name}: action {a.tolist()} contains NaN or inf; actions must be finite.")
        return np.clip(a, -1.0, 1.0)

    def _twist_from_action(self, action: np.ndarray) -> np.ndarray:
        twist = np.zeros(6)
        twist[list(self.task.motion_axes)] = action[: len(self.task.motion_axes)]
        twist *= self._scale
        pos = self._tcp_position
        # Hold the axes the task does not allow at their reference (start height, tool down).
        for axis in range(3):
            if not self._free_axes[axis]:
                twist[axis] = HOLD_GAIN * (self.task.start_position[axis] - pos[axis])
        if not self._free_axes[3:].any():
            err = rotation_error(self._tool_down_matrix, quat_to_matrix(self._tcp_orientation))
            twist[3:] = HOLD_GAIN * err
        # Position limits: no velocity that would carry the TCP past them within this step.
        nxt = pos + twist[:3] * CONTROL_DT
        over, under = nxt > self._high, nxt < self._low
        if over.any() or under.any():
            twist[:3] = np.where(over, (self._high - pos) / CONTROL_DT, twist[:3])
            twist[:3] = np.where(under, (self._low - pos) / CONTROL_DT, twist[:3])
            twist[:3] = np.clip(twist[:3], -self.task.max_linear_speed, self.task.max_linear_speed)
        return twist

    def _observation(self) -> dict[str, np.ndarray]:
        self._tcp_position, self._tcp_orientation = self.robot.tcp_pose()
        agent_pos, env_state = self._observe_parts()
        obs = {"agent_pos": agent_pos, "environment_state": env_state}
        if self.obs_type == "pixels_state":
            obs["pixels"] = self._camera_image(self.image_size, self.image_size)
        return obs

    def _info(self) -> dict[str, Any]:
        return {"is_success": self._success_steps >= SUCCESS_HOLD_STEPS, "distance": self.task_distance()}

    def _camera_image(self, width: int, height: int) -> np.ndarray:
        view = p.computeViewMatrixFromYawPitchRoll(WORKSPACE_CENTRE, 0.9, 90, -40, 0, 2, physicsClientId=self.client)
        proj = p.computeProjectionMatrixFOV(50, width / height, 0.05, 5.0, physicsClientId=self.client)
        renderer = p.ER_BULLET_HARDWARE_OPENGL if self.render_mode == "human" else p.ER_TINY_RENDERER
        _, _, rgba, _, _ = p.getCameraImage(
            width, height, view, proj, renderer=renderer, physicsClientId=self.client
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()

    def _pace_real_time(self) -> None:
        now = time.perf_counter()
        wait = CONTROL_DT - (now - self._last_wall)
        if wait > 0:
            time.sleep(wait)
        self._last_wall = time.perf_counter()

    # -- state for look-ahead and determinism ------------------------------------------------
    @property
    def step_count(self) -> int:
        return self._step_count

    def snapshot(self) -> EnvSnapshot:
        """Save the whole state; pair with ``restore`` and ``release``."""
        return EnvSnapshot(
            bullet_state=p.saveState(physicsClientId=self.client),
            step_count=self._step_count,
            success_steps=self._success_steps,
            gripper_closed=self._gripper_closed,
            rng_state=self.np_random.bit_generator.state,
            tcp_position=self._tcp_position.copy(),
            tcp_orientation=self._tcp_orientation.copy(),
            extra=self._extra_state(),
        )

    def restore(self, snap: EnvSnapshot) -> None:
        p.restoreState(stateId=snap.bullet_state, physicsClientId=self.client)
        self._step_count = snap.step_count
        self._success_steps = snap.success_steps
        self._gripper_closed = snap.gripper_closed
        self.np_random.bit_generator.state = snap.rng_state
        self._tcp_position = snap.tcp_position.copy()
        self._tcp_orientation = snap.tcp_orientation.copy()
        self._set_extra_state(snap.extra)
        if self.task.has_gripper:
            self.robot.command_gripper(self._gripper_closed)

    def release(self, snap: EnvSnapshot) -> None:
        p.removeState(snap.bullet_state, physicsClientId=self.client)

    # -- handy for experts and tests ---------------------------------------------------------
    def body_pose(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        return np.asarray(pos), np.asarray(orn)

    def set_body_pose(self, body: int, position, yaw: float = 0.0) -> None:
        orn = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        p.resetBasePositionAndOrientation(body, position, orn, physicsClientId=self.client)
        p.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0), physicsClientId=self.client)

    @property
    def tcp_position(self) -> np.ndarray:
        return self._tcp_position.copy()

    @property
    def tcp_orientation(self) -> np.ndarray:
        return self._tcp_orientation.copy()

    @property
    def gripper_closed(self) -> bool:
        return self._gripper_closed
