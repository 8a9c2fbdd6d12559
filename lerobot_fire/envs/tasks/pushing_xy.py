"""PushingXY: push a light cube with a rod until it touches the (movable) goal cube."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from lerobot_fire.envs.base_env import TABLE_TOP_Z, FireTaskEnv, TaskSpec
from lerobot_fire.envs.rotations import planar_yaw, quat_to_matrix

CUBE_HALF = 0.03
GOAL_XY = (0.75, 0.05)
CUBE_X_RANGE = (0.625, 0.875)
CUBE_Y_RANGE = (-0.20, -0.10)

SPEC = TaskSpec(
    name="PushingXY-v0",
    horizon=70,
    tool="rod",
    motion_axes=(0, 1),
    has_gripper=False,
    start_position=(0.75, -0.30, TABLE_TOP_Z + 0.015),
    position_low=(0.50, -0.40, 0.60),
    position_high=(1.00, 0.20, 0.80),
    success_radius=0.085,
    agent_pos_names=("ee_x", "ee_y"),
    environment_state_names=(
        "cube_x",
        "cube_y",
        "goal_x",
        "goal_y",
        "cube_cos4yaw",
        "cube_sin4yaw",
    ),
    instruction="Push the red cube against the blue goal cube.",
    action_names=("vx", "vy"),
)


class PushingXYEnv(FireTaskEnv):
    spec_task = SPEC

    def _build_objects(self) -> None:
        half = (CUBE_HALF,) * 3
        self.cube = self._make_box(half, 0.03, 0.3, (0.85, 0.15, 0.15, 1))
        self.goal = self._make_box(half, 0.1, 0.7, (0.15, 0.3, 0.85, 1))

    def _randomize_objects(self, rng: np.random.Generator) -> None:
        x = rng.uniform(*CUBE_X_RANGE)
        y = rng.uniform(*CUBE_Y_RANGE)
        yaw = rng.uniform(0.0, math.pi / 2)
        self.set_body_pose(self.cube, (x, y, TABLE_TOP_Z + CUBE_HALF), yaw)
        self.set_body_pose(self.goal, (*GOAL_XY, TABLE_TOP_Z + CUBE_HALF), 0.0)

    def _observe_parts(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.client
        cube_pos, cube_orn = p.getBasePositionAndOrientation(self.cube, physicsClientId=c)
        goal_pos, _ = p.getBasePositionAndOrientation(self.goal, physicsClientId=c)
        self._cube_pos, self._goal_pos = np.asarray(cube_pos), np.asarray(goal_pos)
        yaw = planar_yaw(quat_to_matrix(cube_orn))
        agent = self._tcp_position[:2].copy()
        env = np.array(
            [
                cube_pos[0],
                cube_pos[1],
                goal_pos[0],
                goal_pos[1],
                math.cos(4 * yaw),
                math.sin(4 * yaw),
            ]
        )
        return agent, env

    def task_distance(self) -> float:
        return float(np.linalg.norm(self._cube_pos - self._goal_pos))
