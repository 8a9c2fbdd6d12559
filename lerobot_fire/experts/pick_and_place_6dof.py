"""Expert for PickAndPlace6Dof: turn the fingers across the block, descend, grasp, carry, release.

From odd states it first straightens a tilted tool (rising in place, so that tilted
fingers do not sweep the block away), grasps a block that lies partly out of reach off
centre along its long axis, and knocks a block that stands on its end over first.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from lerobot_fire.envs.base_env import TABLE_TOP_Z, TOOL_DOWN
from lerobot_fire.envs.rotations import planar_yaw, quat_to_matrix, rotation_error, wrap_angle
from lerobot_fire.envs.tasks.pick_and_place_6dof import BLOCK_HALF, PLATE_HALF
from lerobot_fire.envs.ur10_urdf import FINGER_TRAVEL
from lerobot_fire.experts.base import ScriptedExpert

HOVER_Z = 0.73
GRASP_Z = TABLE_TOP_Z + BLOCK_HALF[2]
CARRY_Z = 0.75
PLATE_TOP_Z = TABLE_TOP_Z + 2 * PLATE_HALF[2]
RELEASE_Z = PLATE_TOP_Z + 2 * BLOCK_HALF[2] + 0.015  # TCP height at which a carried block is let go
TOP_Z = 0.80  # the tool's upper position limit: the knock-over approach height
OPEN, CLOSE = -1.0, 1.0
# With less than this between the finger faces (m), the block cannot be between them.
GRASPED_GAP = 0.015
MAX_TILT = 0.3  # rad: above this, straighten the tool before moving sideways
RELEASE_XY = 0.02  # a carried block is let go this near (xy) over the goal
OFF_CENTRE = BLOCK_HALF[0] - 0.02  # how far along its long axis from its centre a block may be held
PUSH_START = 0.07  # a standing block is pushed over from this far behind its centre
STANDING = 0.7  # |z component| of the block's long axis above which it stands on its end
_TOOL_DOWN_M = quat_to_matrix(TOOL_DOWN)
_DIRECTIONS = np.array(
    [[math.cos(a), math.sin(a)] for a in np.linspace(-math.pi, math.pi, 24, endpoint=False)]
)
_OFFSETS = np.linspace(-OFF_CENTRE, OFF_CENTRE, 31)  # candidate grasp points along the long axis


def _rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap_angle_half(a: float) -> float:
    """Wrap to [-pi/2, pi/2): the gripper's two-fold symmetry makes yaw a modulo-pi angle."""
    return (a + math.pi / 2) % math.pi - math.pi / 2


class PickAndPlace6DofExpert(ScriptedExpert):
    # -- reading the scene ---------------------------------------------------------------------
    def _grasped(self) -> bool:
        """Both fingers touch the block, and it is between them (shut fingers touch it from one side)."""
        env = self.env
        body, block, c = env.robot.body, env.block, env.client
        if float(np.sum(env.robot.finger_openings())) * FINGER_TRAVEL < GRASPED_GAP:
            return False
        return all(
            len(p.getContactPoints(body, block, link, -1, physicsClientId=c)) > 0
            for link in env.robot.finger_links
        )

    def _block(self) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = p.getBasePositionAndOrientation(self.env.block, physicsClientId=self.env.client)
        return np.asarray(pos), quat_to_matrix(orn)

    def _grasp_point(self, block: np.ndarray, axis_xy: np.ndarray) -> np.ndarray:
        """Where on the block's long axis to grasp it: the centre, else the reachable point nearest it."""
        low = np.asarray(self.task.position_low[:2]) + 0.003
        high = np.asarray(self.task.position_high[:2]) - 0.003
        centre = block[:2]
        if np.all(centre >= low) and np.all(centre <= high):
            return centre.copy()
        norm = float(np.linalg.norm(axis_xy))
        if norm < 1e-6:
            return np.clip(centre, low, high)
        points = centre + _OFFSETS[:, None] * (axis_xy / norm)
        violation = np.max(np.maximum(low - points, 0.0) + np.maximum(points - high, 0.0), axis=1)
        return points[int(np.argmin(violation + 1e-3 * np.abs(_OFFSETS)))]

    def unsolvable_reason(self) -> str | None:
        block, rot = self._block()
        if self.off_table(block):
            return "block off the table"
        axis = rot[:, 0]
        if abs(axis[2]) > STANDING:
            starts = block[:2] - PUSH_START * _DIRECTIONS
            if min(self._outside(start, 0.0) for start in starts) > 0.0:
                return "block stands on its end too near the reach limits to push it over"
            return None
        point = self._grasp_point(block, axis[:2] * BLOCK_HALF[0])
        if not self.within_reach(point, 0.005):
            return "block out of the gripper's reach"
        return None

    # -- motion --------------------------------------------------------------------------------
    def _motion(self, target_pos, target_yaw: float, current_rot: np.ndarray) -> np.ndarray:
        lin = self.velocity_towards(target_pos, self.env.tcp_position)
        target = _rz(target_yaw) @ _TOOL_DOWN_M
        ang = 6.0 * rotation_error(target, current_rot) / self.task.max_angular_speed
        peak = np.max(np.abs(ang))
        if peak > 1.0:
            ang = ang / peak
        return np.concatenate([lin, ang])

    def clean_action(self) -> np.ndarray:
        env = self.env
        e = env.tcp_position
        rot = quat_to_matrix(env.tcp_orientation)
        tool_yaw = planar_yaw(rot)
        tilt = math.acos(float(np.clip(-rot[2, 2], -1.0, 1.0)))  # tool z from straight down
        block, block_rot = self._block()
        goal = self.goal_point(env._goal)
        grasped = self._grasped()

        if grasped and env.gripper_closed:
            return self._carry(e, tool_yaw, rot, block, goal)
        to_goal = float(np.linalg.norm(block - goal))
        if self.goal_override is None and to_goal < 0.8 * self.task.success_radius:
            # On the plate: let go and back off upwards.
            return np.array([*self._motion([*e[:2], CARRY_Z], tool_yaw, rot), OPEN])
        if self.goal_override is not None and np.linalg.norm(block[:2] - goal[:2]) < 0.03:
            return np.array([*self._motion([*e[:2], CARRY_Z], tool_yaw, rot), OPEN])

        if tilt > MAX_TILT:
            # A tilted hand sweeps its fingers through the scene: straighten it, rising in place.
            z = max(e[2], HOVER_Z)
            return np.array([*self._motion([*e[:2], z], tool_yaw, rot), OPEN])

        axis = block_rot[:, 0]  # the block's long axis
        if abs(axis[2]) > STANDING:
            return self._knock_over(e, tool_yaw, rot, block, goal)

        # Fingers close across the block's short axis: tool x perpendicular to the long axis.
        block_yaw = math.atan2(axis[1], axis[0])
        target_yaw = tool_yaw + wrap_angle_half(block_yaw + math.pi / 2 - tool_yaw)
        grasp_xy = self._grasp_point(block, axis[:2])
        grasp_z = max(block[2], GRASP_Z)
        offset = grasp_xy - e[:2]
        xy_err = float(np.linalg.norm(offset))
        across = abs(float(offset @ rot[:2, 0]))  # along the closing axis: the fingers' margin
        along = abs(float(offset @ rot[:2, 1]))  # along the block: it is long
        yaw_err = abs(wrap_angle(target_yaw - tool_yaw))
        # Tight alignment to start down from the hover height, looser to carry on once low
        # (so that noise on the way down does not send the hand back up).
        aligned = across < 0.01 and along < 0.02 and yaw_err < 0.1 and tilt < 0.1
        roughly = across < 0.018 and along < 0.04 and yaw_err < 0.2 and tilt < 0.15
        opening = float(np.min(env.robot.finger_openings()))
        low = e[2] < HOVER_Z - 0.01

        # Closing round the block (between the fingers, at finger height): keep closing.
        rel = rot.T @ (block - e)  # block centre in the tool frame (z points down, x closes)
        between = (
            abs(rel[0]) < FINGER_TRAVEL - BLOCK_HALF[1] + 0.008 and abs(rel[1]) < OFF_CENTRE + 0.02
        )
        at_height = -0.04 < rel[2] < 0.02
        if env.gripper_closed and between and at_height and opening > 0.05:
            return np.array([*self._motion([*grasp_xy, grasp_z], target_yaw, rot), CLOSE])
        ready = opening > 0.9 and (roughly if low else aligned)
        if ready and e[2] < grasp_z + 0.012:
            return np.array([*self._motion([*grasp_xy, grasp_z], target_yaw, rot), CLOSE])
        if ready:
            return np.array([*self._motion([*grasp_xy, grasp_z], target_yaw, rot), OPEN])
        if low and (opening < 0.9 or xy_err < 0.15):
            # Low but not ready: half-closed fingers, or within 15 cm of the block and not over
            # it. Up first (opening), so that the fingers do not sweep into the block.
            return np.array([*self._motion([*e[:2], HOVER_Z], target_yaw, rot), OPEN])
        return np.array([*self._motion([*grasp_xy, HOVER_Z], target_yaw, rot), OPEN])

    def _carry(self, e, tool_yaw, rot, block, goal) -> np.ndarray:
        """Carry a grasped block so that its centre (not the TCP) ends over the goal, and release."""
        offset = e[:2] - block[:2]
        target_xy = goal[:2] + offset
        near = float(np.linalg.norm(target_xy - e[:2]))
        if not self.within_reach(target_xy, 0.01):
            # Held so far off centre that the block cannot be brought over the goal: put it down.
            return np.array([*self._motion([*e[:2], e[2] - 0.03], tool_yaw, rot), OPEN])
        if np.linalg.norm(block[:2] - goal[:2]) < RELEASE_XY and e[2] < RELEASE_Z + 0.025:
            return np.array([*self._motion(e, tool_yaw, rot), OPEN])  # over the plate: let go
        # Down over the goal; once on the way down, a little noise does not send it back up.
        over = near < 0.02 or (near < 0.035 and e[2] < CARRY_Z - 0.01)
        lifted = e[2] > CARRY_Z - 0.03 or over
        z = RELEASE_Z if over else CARRY_Z
        xy = target_xy if lifted else e[:2]
        return np.array([*self._motion([*xy, z], tool_yaw, rot), CLOSE])

    def _knock_over(self, e, tool_yaw, rot, block, goal) -> np.ndarray:
        """Push the top of a block that stands on its end so that it falls over (towards the goal)."""
        towards = self._fall_direction(e, block, goal)
        start = (
            block[:2] - PUSH_START * towards
        )  # the side to push from, opposite the fall direction
        push_z = (
            block[2] + BLOCK_HALF[0] - 0.02
        )  # TCP height that puts the fingertips below the top
        s = float((e[:2] - block[:2]) @ towards)  # how far along the push line the tool is
        lateral = float(np.linalg.norm(e[:2] - (block[:2] + s * towards)))
        on_line = lateral < 0.015 and s < 0.1
        closed = float(np.max(self.env.robot.finger_openings())) < 0.1  # no block slips in between
        if on_line and e[2] < push_z + 0.012 and closed:
            through = block[:2] + 0.15 * towards  # low enough: push through the top
            return np.array([*self._motion([*through, push_z], tool_yaw, rot), CLOSE])
        if on_line and s < -0.06 and closed:  # behind the block: go down beside it
            return np.array([*self._motion([*e[:2], push_z], tool_yaw, rot), CLOSE])
        if e[2] < TOP_Z - 0.01 and np.linalg.norm(e[:2] - block[:2]) < PUSH_START + 0.01:
            return np.array([*self._motion([*e[:2], TOP_Z], tool_yaw, rot), CLOSE])  # clear the top
        return np.array([*self._motion([*start, TOP_Z], tool_yaw, rot), CLOSE])

    def _fall_direction(self, e, block, goal) -> np.ndarray:
        """Which way to knock a standing block over: onto reachable ground near the goal.

        The way the tool already faces is preferred, so the choice does not flip-flop while
        the block slides during the push.
        """
        facing = block[:2] - e[:2]
        norm = float(np.linalg.norm(facing))
        # Only a hand already at the block has a side to keep to.
        facing = facing / norm if 1e-6 < norm < PUSH_START + 0.03 else np.zeros(2)
        best, best_cost = np.array([1.0, 0.0]), math.inf
        for d in _DIRECTIONS:
            start, landing = block[:2] - PUSH_START * d, block[:2] + BLOCK_HALF[0] * d
            violation = self._outside(start, 0.005) + self._outside(landing, 0.02)
            cost = float(np.linalg.norm(landing - goal[:2])) + 0.3 * (1.0 - float(d @ facing))
            cost += 10.0 * violation
            if cost < best_cost:
                best, best_cost = d, cost
        return best

    def _outside(self, xy, margin: float) -> float:
        """How far ``xy`` is outside the tool's xy limits shrunk by ``margin`` (0 inside)."""
        low = np.asarray(self.task.position_low[:2]) + margin
        high = np.asarray(self.task.position_high[:2]) - margin
        return float(np.sum(np.maximum(low - xy, 0.0) + np.maximum(xy - high, 0.0)))
