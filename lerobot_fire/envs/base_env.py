"""The shared machinery of the three tasks: physics client, table, UR10, control loop, success rule."""

from __future__ import annotations

import abc
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pybullet as p

from lerobot_fire.envs.robot import UR10
from lerobot_fire.envs.rotations import quat_from_rotvec, quat_mul, quat_rotvec_between

PHYSICS_DT = 0.01
ACTION_REPEAT = 10
CONTROL_DT = PHYSICS_DT * ACTION_REPEAT
FPS = round(1.0 / CONTROL_DT)
SUCCESS_HOLD_STEPS = 5
SETTLE_STEPS = 50  # physics steps at reset that let the objects come to rest (see _settle_objects)
TABLE_TOP_Z = 0.625
WORKSPACE_CENTRE = (0.75, -0.15, 0.70)
ROBOT_BASE = (0.0, -0.15, TABLE_TOP_Z)
# The TCP's start orientation: tool pointing down, fingers closing along world x.
TOOL_DOWN = (1.0, 0.0, 0.0, 0.0)
ELBOW_UP_REST = (0.0, -2.2, -1.6, -0.9, 1.5708, 0.0)
HOLD_GAIN = 5.0  # 1/s, pulls the TCP back to its pose reference (see _twist_from_action)
# How far the pose reference may run ahead of a TCP that is blocked (pushing on the table or an
# object), so that a blocked arm does not wind up and lurch when it is freed.
MAX_POSITION_LAG = 0.01  # m
MAX_ROTATION_LAG = 0.1  # rad

OBS_TYPES = ("state", "pixels_state")


def _display_available() -> bool:
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


@dataclass(frozen=True)
class TaskSpec:
    """The numbers that define one task (see TASKS.md)."""

    name: str
    horizon: int
    tool: str
    motion_axes: tuple[
        int, ...
    ]  # indices into the twist (vx, vy, vz, wx, wy, wz) the action drives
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
    ref_position: list[float]
    ref_orientation: tuple[float, float, float, float]
    extra: dict


class FireTaskEnv(gym.Env, abc.ABC):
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
            raise ValueError(
                f"reward_type={reward_type!r} is not supported; use 'sparse' or 'dense'."
            )
        self.task = self.spec_task
        self.render_mode = render_mode
        self.obs_type = obs_type
        self.image_size = int(image_size)
        self.render_size = tuple(render_size)
        self.terminate_on_success = terminate_on_success
        self.reward_type = reward_type

        spaces = {
            "agent_pos": gym.spaces.Box(
                -np.inf, np.inf, (len(self.task.agent_pos_names),), np.float64
            ),
            "environment_state": gym.spaces.Box(
                -np.inf, np.inf, (len(self.task.environment_state_names),), np.float64
            ),
        }
        if obs_type == "pixels_state":
            spaces["pixels"] = gym.spaces.Box(
                0, 255, (self.image_size, self.image_size, 3), np.uint8
            )
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.task.action_dim,), np.float32)

        # Without a display p.GUI would end the whole process; run headless instead.
        self._gui = render_mode == "human" and _display_available()
        if render_mode == "human" and not self._gui:
            warnings.warn(
                "render_mode='human' needs a display (DISPLAY is not set); running without a window.",
                stacklevel=2,
            )
        self.client = p.connect(p.GUI if self._gui else p.DIRECT)
        if self._gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=self.client)
            p.resetDebugVisualizerCamera(
                1.1, 90, -35, WORKSPACE_CENTRE, physicsClientId=self.client
            )
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        p.setTimeStep(PHYSICS_DT, physicsClientId=self.client)
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=self.client)
        self._build_table()
        self.robot = UR10(self.client, self.task.tool, ROBOT_BASE)
        for link in range(-1, p.getNumJoints(self.robot.body, physicsClientId=self.client)):
            p.setCollisionFilterPair(
                self.robot.body, self.pedestal, link, -1, 0, physicsClientId=self.client
            )
        self._start_q = self._start_joint_positions()
        self.robot.set_joint_positions(self._start_q)
        self._build_objects()
        self._objects = [  # the bodies a task moves about (dynamic, not the robot)
            body
            for body in (
                p.getBodyUniqueId(i, physicsClientId=self.client)
                for i in range(p.getNumBodies(physicsClientId=self.client))
            )
            if body != self.robot.body
            and p.getDynamicsInfo(body, -1, physicsClientId=self.client)[0] > 0
        ]
        self._initial_state = p.saveState(physicsClientId=self.client)

        scale = [self.task.max_linear_speed] * 3 + [self.task.max_angular_speed] * 3
        self._axis_scale = [(axis, scale[axis]) for axis in self.task.motion_axes]
        self._free_axes = [axis in self.task.motion_axes for axis in range(6)]
        self._rotation_free = any(self._free_axes[3:])
        self._low = tuple(float(v) for v in self.task.position_low)
        self._high = tuple(float(v) for v in self.task.position_high)
        self._step_count = 0
        self._success_steps = 0
        self._gripper_closed = False
        self._tcp_position = np.zeros(3)
        self._tcp_orientation = np.array(TOOL_DOWN)
        # The pose the TCP should be at: integrates the commanded velocity (see _twist_from_action).
        self._ref_position = [float(v) for v in self.task.start_position]
        self._ref_orientation = TOOL_DOWN
        self._last_wall = 0.0

    # -- subclass hooks ----------------------------------------------------------------------
    @abc.abstractmethod
    def _build_objects(self) -> None:
        """Create the task's bodies (once per env)."""

    @abc.abstractmethod
    def _randomize_objects(self, rng: np.random.Generator) -> None:
        """Place the bodies for a new episode from the env's seeded generator."""

    @abc.abstractmethod
    def _observe_parts(self) -> tuple[np.ndarray, np.ndarray]:
        """(agent_pos, environment_state) of the current state."""

    @abc.abstractmethod
    def task_distance(self) -> float:
        """The distance the success rule compares with the task's radius."""

    def _extra_state(self) -> dict:
        return {}

    def _set_extra_state(self, extra: dict) -> None:
        pass

    # -- scene helpers -----------------------------------------------------------------------
    def _build_table(self) -> None:
        c = self.client
        half = (0.45, 0.55, 0.025)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=half, rgbaColor=(0.82, 0.72, 0.58, 1), physicsClientId=c
        )
        self.table = p.createMultiBody(
            0, col, vis, (0.8, -0.15, TABLE_TOP_Z - half[2]), physicsClientId=c
        )
        ped = (0.1, 0.1, TABLE_TOP_Z / 2)
        pcol = p.createCollisionShape(p.GEOM_BOX, halfExtents=ped, physicsClientId=c)
        pvis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=ped, rgbaColor=(0.3, 0.3, 0.32, 1), physicsClientId=c
        )
        self.pedestal = p.createMultiBody(
            0, pcol, pvis, (ROBOT_BASE[0], ROBOT_BASE[1], TABLE_TOP_Z / 2), physicsClientId=c
        )

    def _forget_contacts(self) -> None:
        """Drop the objects' cached contacts (warm-start impulses, friction anchors).

        ``restoreState`` does not clear contact manifolds that the saved state lacks, so
        without this an episode would depend on how the previous one ended. Taking an
        object out of collision and back drops its broadphase pairs and their manifolds.
        """
        c = self.client
        for body in self._objects:
            p.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=c)
            p.setCollisionFilterGroupMask(body, -1, 1, -1, physicsClientId=c)
        # The arm's moving links (dynamic: group 1, mask all), e.g. a tool resting on the table.
        for link in range(p.getNumJoints(self.robot.body, physicsClientId=c)):
            p.setCollisionFilterGroupMask(self.robot.body, link, 0, 0, physicsClientId=c)
            p.setCollisionFilterGroupMask(self.robot.body, link, 1, -1, physicsClientId=c)

    def _settle_objects(self) -> None:
        """Let the freshly placed objects come to rest before the episode starts.

        An object placed exactly on the table sinks about 1 mm in its first physics step
        (its new contact is not yet solved) and the solver needs about 0.5 s to push it back
        out; without this every episode would start with its objects bobbing. The arm is
        put back at its start pose afterwards (it sags a little while its motors hold).
        """
        self.robot.apply_twist(np.zeros(6))
        for _ in range(SETTLE_STEPS):
            p.stepSimulation(physicsClientId=self.client)
        self.robot.set_joint_positions(self._start_q)

    def _make_box(self, half_extents, mass, friction, color, position=(0, 0, 1)) -> int:
        c = self.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half_extents, physicsClientId=c)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=half_extents, rgbaColor=color, physicsClientId=c
        )
        body = p.createMultiBody(mass, col, vis, position, physicsClientId=c)
        # The friction anchor keeps a resting object from creeping over the table.
        p.changeDynamics(body, -1, lateralFriction=friction, frictionAnchor=1, physicsClientId=c)
        return body

    def _start_joint_positions(self) -> list[float]:
        key = self.task.name
        if key not in FireTaskEnv._joint_cache:
            FireTaskEnv._joint_cache[key] = self.robot.solve_ik(
                self.task.start_position, TOOL_DOWN, ELBOW_UP_REST
            )
        return FireTaskEnv._joint_cache[key]

    # -- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        p.restoreState(stateId=self._initial_state, physicsClientId=self.client)
        self.robot.set_joint_positions(self._start_q)
        self._step_count = 0
        self._success_steps = 0
        self._gripper_closed = False
        self._ref_position = [float(v) for v in self.task.start_position]
        self._ref_orientation = TOOL_DOWN
        self.robot.command_gripper(False)
        self._randomize_objects(self.np_random)
        self._forget_contacts()
        self._settle_objects()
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
            raise ValueError(
                f"{self.task.name}: action {a.tolist()} contains NaN or inf; actions must be finite."
            )
        return np.clip(a, -1.0, 1.0)

    def _twist_from_action(self, action: np.ndarray) -> np.ndarray:
        """The TCP twist for one control step: the commanded velocity plus pose feedback.

        PyBullet's velocity motors let a loaded arm creep (about 0.3 mm/s under gravity) and
        contacts knock the tool about, so a pure velocity command drifts. The env keeps a pose
        reference that integrates the commanded velocity (axes a task does not allow keep their
        start value) and adds ``HOLD_GAIN`` times the pose error: zero action holds the pose.
        Plain Python floats: this runs every control step and the vectors are tiny.
        """
        cmd = [0.0] * 6
        for i, (axis, scale) in enumerate(self._axis_scale):
            cmd[axis] = float(action[i]) * scale
        free, low, high, ref = self._free_axes, self._low, self._high, self._ref_position
        speed = self.task.max_linear_speed
        pos = self._tcp_position.tolist()
        twist = [0.0] * 6
        for k in range(3):
            x, r = pos[k], ref[k]
            if free[k]:
                # A blocked TCP drags its reference along, at most MAX_POSITION_LAG behind; the
                # reference stays inside the position limits, so the command cannot leave them.
                r = min(max(r, x - MAX_POSITION_LAG), x + MAX_POSITION_LAG)
                new = min(max(r + cmd[k] * CONTROL_DT, low[k]), high[k])
            else:
                new = r
            v = (new - r) / CONTROL_DT + HOLD_GAIN * (r - x)
            # Guard: no velocity that would carry the TCP past a limit within this step.
            if x + v * CONTROL_DT > high[k]:
                v = (high[k] - x) / CONTROL_DT
            elif x + v * CONTROL_DT < low[k]:
                v = (low[k] - x) / CONTROL_DT
            twist[k] = min(max(v, -speed), speed)
            ref[k] = new
        # Orientation: the same, with a quaternion reference and a world-frame angular velocity.
        current = tuple(self._tcp_orientation.tolist())
        err = quat_rotvec_between(self._ref_orientation, current)
        if self._rotation_free:
            angle = math.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
            if angle > MAX_ROTATION_LAG:
                err = tuple(e * (MAX_ROTATION_LAG / angle) for e in err)
                self._ref_orientation = quat_mul(quat_from_rotvec(*err), current)
            step = quat_from_rotvec(cmd[3] * CONTROL_DT, cmd[4] * CONTROL_DT, cmd[5] * CONTROL_DT)
            self._ref_orientation = quat_mul(step, self._ref_orientation)
        for k in range(3):
            twist[3 + k] = cmd[3 + k] + HOLD_GAIN * err[k]
        return np.array(twist)

    def _observation(self) -> dict[str, np.ndarray]:
        self._tcp_position, self._tcp_orientation = self.robot.tcp_pose()
        agent_pos, env_state = self._observe_parts()
        obs = {"agent_pos": agent_pos, "environment_state": env_state}
        if self.obs_type == "pixels_state":
            obs["pixels"] = self._camera_image(self.image_size, self.image_size)
        return obs

    def _info(self) -> dict[str, Any]:
        return {
            "is_success": self._success_steps >= SUCCESS_HOLD_STEPS,
            "distance": self.task_distance(),
        }

    def _camera_image(self, width: int, height: int) -> np.ndarray:
        view = p.computeViewMatrixFromYawPitchRoll(
            WORKSPACE_CENTRE, 0.9, 90, -40, 0, 2, physicsClientId=self.client
        )
        proj = p.computeProjectionMatrixFOV(
            50, width / height, 0.05, 5.0, physicsClientId=self.client
        )
        renderer = p.ER_BULLET_HARDWARE_OPENGL if self._gui else p.ER_TINY_RENDERER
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
            ref_position=list(self._ref_position),
            ref_orientation=self._ref_orientation,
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
        self._ref_position = list(snap.ref_position)
        self._ref_orientation = snap.ref_orientation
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

    @property
    def task_description(self) -> str:
        """The language instruction; lerobot-eval reads it from every sub-env."""
        return self.task.instruction
