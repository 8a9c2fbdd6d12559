"""PickAndPlace6Dof: grasp a long block of random yaw and put it on a plate, with full 6-DoF motion."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from lerobot_fire.envs.base_env import TABLE_TOP_Z, TOOL_DOWN, FireTaskEnv, TaskSpec
from lerobot_fire.envs.rotations import (
    canonical_quat,
    planar_yaw,
    quat_conjugate,
    quat_multiply,
    quat_to_matrix,
)

BLOCK_HALF = (0.075, 0.03, 0.03)
# 4 mm thick: at the lowest TCP height (z = 0.64) the fingertips (1 cm below the TCP) clear it.
PLATE_HALF = (0.10, 0.10, 0.002)
PLATE_XY = (0.75, 0.0)
BLOCK_CENTRE = (0.75, -0.25)
BLOCK_SQUARE_HALF = 0.025

SPEC = TaskSpec(
    name="PickAndPlace6Dof-v0",
    horizon=80,
    tool="gripper",
    motion_axes=(0, 1, 2, 3, 4, 5),
    has_gripper=True,
    start_position=(0.75, -0.15, 0.78),
    position_low=(0.55, -0.45, 0.64),
    position_high=(0.90, 0.05, 0.80),
    success_radius=0.075,
    agent_pos_names=(
        "ee_x",
        "ee_y",
        "ee_z",
        "ee_qx",
        "ee_qy",
        "ee_qz",
        "ee_qw",
        "finger_l",
        "finger_r",
    ),
    environment_state_names=(
        "goal_x",
        "goal_y",
        "goal_z",
        "block_x",
        "block_y",
        "block_z",
        "block_cos2yaw",
        "block_sin2yaw",
    ),
    instruction="Pick up the long block and put it on the plate.",
    action_names=("vx", "vy", "vz", "wx", "wy", "wz", "gripper"),
)

_TOOL_DOWN_INV = quat_conjugate(TOOL_DOWN)


class PickAndPlace6DofEnv(FireTaskEnv):
    spec_task = SPEC

    def _build_objects(self) -> None:
        self.block = self._make_box(BLOCK_HALF, 0.05, 1.0, (0.85, 0.45, 0.1, 1))
        c = self.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=PLATE_HALF, physicsClientId=c)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=PLATE_HALF, rgbaColor=(0.3, 0.5, 0.9, 1), physicsClientId=c
        )
        plate_pos = (*PLATE_XY, TABLE_TOP_Z + PLATE_HALF[2])
        self.plate = p.createMultiBody(0, col, vis, plate_pos, physicsClientId=c)
        self._goal = np.asarray(plate_pos)

    def _randomize_objects(self, rng: np.random.Generator) -> None:
        x = BLOCK_CENTRE[0] + rng.uniform(-BLOCK_SQUARE_HALF, BLOCK_SQUARE_HALF)
        y = BLOCK_CENTRE[1] + rng.uniform(-BLOCK_SQUARE_HALF, BLOCK_SQUARE_HALF)
        yaw = rng.uniform(-math.pi, math.pi)
        self.set_body_pose(self.block, (x, y, TABLE_TOP_Z + BLOCK_HALF[2]), yaw)

    def tool_relative_quat(self) -> np.ndarray:
        """The TCP orientation relative to the start (tool-down) orientation, w >= 0.

        Relative to tool-down, the nominal pose is the identity, far from the w = 0
        sign flip that the raw tool-down quaternion (1, 0, 0, 0) sits on.
        """
        return canonical_quat(quat_multiply(self._tcp_orientation, _TOOL_DOWN_INV))

    def _observe_parts(self) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = p.getBasePositionAndOrientation(self.block, physicsClientId=self.client)
        self._block_pos = np.asarray(pos)
        self._block_yaw = planar_yaw(quat_to_matrix(orn))
        fingers = self.robot.finger_openings()
        agent = np.concatenate([self._tcp_position, self.tool_relative_quat(), fingers])
        env = np.concatenate(
            [
                self._goal,
                self._block_pos,
                [math.cos(2 * self._block_yaw), math.sin(2 * self._block_yaw)],
            ]
        )
        return agent, env

    def task_distance(self) -> float:
        return float(np.linalg.norm(self._block_pos - self._goal))
