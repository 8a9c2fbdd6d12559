"""Expert for PickAndPlace6Dof: turn the fingers across the block, descend, grasp, carry, release."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from lerobot_fire.envs.base_env import TABLE_TOP_Z, TOOL_DOWN
from lerobot_fire.envs.rotations import planar_yaw, quat_to_matrix, rotation_error, wrap_angle
from lerobot_fire.envs.tasks.pick_and_place_6dof import BLOCK_HALF, PLATE_HALF
from lerobot_fire.experts.base import ScriptedExpert

HOVER_Z = 0.73
GRASP_Z = TABLE_TOP_Z + BLOCK_HALF[2]
CARRY_Z = 0.75
RELEASE_Z = TABLE_TOP_Z + 2 * PLATE_HALF[2] + 2 * BLOCK_HALF[2] + 0.015
OPEN, CLOSE = -1.0, 1.0
_TOOL_DOWN_M = quat_to_matrix(TOOL_DOWN)


def _rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class PickAndPlace6DofExpert(ScriptedExpert):
    def _grasped(self) -> bool:
        env = self.env
        return all(
            len(p.getContactPoints(env.robot.body, env.block, link, -1, physicsClientId=env.client)) > 0
            for link in env.robot.finger_links
        )

    def _motion(self, target_pos, target_yaw: float) -> np.ndarray:
        env = self.env
        lin = self.velocity_towards(target_pos, env.tcp_position)
        current = quat_to_matrix(env.tcp_orientation)
        target = _rz(target_yaw) @ _TOOL_DOWN_M
        ang = 6.0 * rotation_error(target, current) / self.task.max_angular_speed
        peak = np.max(np.abs(ang))
        if peak > 1.0:
            ang = ang / peak
        return np.concatenate([lin, ang])

    def clean_action(self) -> np.ndarray:
        env = self.env
        e = env.tcp_position
        tool_yaw = planar_yaw(quat_to_matrix(env.tcp_orientation))
        block, block_orn = env.body_pose(env.block)
        goal = env._goal
        on_goal_xy = np.linalg.norm(block[:2] - goal[:2]) < 0.03 and block[2] < RELEASE_Z
        if self._grasped() and env.gripper_closed:
            if np.linalg.norm(block[:2] - goal[:2]) < 0.012 and e[2] < RELEASE_Z + 0.02:
                return np.array([*self._motion(e, tool_yaw), OPEN])  # over the plate: let go
            offset = e[:2] - block[:2]  # carry so that the block (not the TCP) ends over the plate
            target_xy = goal[:2] + offset
            lifted = e[2] > CARRY_Z - 0.03 or np.linalg.norm(target_xy - e[:2]) < 0.02
            z = RELEASE_Z if np.linalg.norm(target_xy - e[:2]) < 0.02 else CARRY_Z
            xy = target_xy if lifted else e[:2]
            return np.array([*self._motion([*xy, z], tool_yaw), CLOSE])
        if on_goal_xy:
            return np.array([*self._motion([*e[:2], CARRY_Z], tool_yaw), OPEN])  # done: back off upwards
        # Fingers must close across the block's short axis: tool x along the block's y axis.
        block_yaw = planar_yaw(quat_to_matrix(block_orn))
        target_yaw = tool_yaw + wrap_angle_half(block_yaw + math.pi / 2 - tool_yaw)
        xy_err = float(np.linalg.norm(block[:2] - e[:2]))
        yaw_err = abs(wrap_angle(target_yaw - tool_yaw))
        aligned = xy_err < 0.012 and yaw_err < 0.1
        opening = float(np.min(env.robot.finger_openings()))
        if aligned and e[2] < GRASP_Z + 0.012:
            return np.array([*self._motion([*block[:2], GRASP_Z], target_yaw), CLOSE])
        if opening < 0.9 and e[2] < HOVER_Z - 0.01 and not aligned:
            # Closed or half-closed fingers near the block: open while rising.
            return np.array([*self._motion([*e[:2], HOVER_Z], tool_yaw), OPEN])
        z = GRASP_Z if aligned and opening > 0.9 else HOVER_Z
        return np.array([*self._motion([*block[:2], z], target_yaw), OPEN])


def wrap_angle_half(a: float) -> float:
    """Wrap to [-pi/2, pi/2): the gripper's two-fold symmetry makes yaw a modulo-pi angle."""
    return (a + math.pi / 2) % math.pi - math.pi / 2
