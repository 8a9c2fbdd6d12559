"""Expert for PickAndPlaceXY: bring the open fingers round the cylinder along y, close, drag it home.

The fingers close along world x at a fixed height. The cylinder enters the open hand
along y (between the fingers, ``|dx| < LANE``); the fingers pass it in x only once they
are more than ``LEVEL`` away from it in y.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from lerobot_fire.envs.tasks.pick_and_place_xy import CYLINDER_RADIUS
from lerobot_fire.envs.ur10_urdf import FINGER_SIZE, FINGER_TRAVEL
from lerobot_fire.experts.base import ScriptedExpert

LANE = 0.012  # |dx| below which the cylinder passes between the open fingers
GRIP_X = FINGER_TRAVEL - CYLINDER_RADIUS  # |dx| within which closing fingers catch the cylinder
LEVEL = (
    CYLINDER_RADIUS + FINGER_SIZE[1] / 2 + 0.012
)  # |dy| beyond which the fingers pass the cylinder
CENTRED = 0.007  # |dy| below which open fingers start to close
HOLD = 0.013  # |dy| below which closing fingers go on closing
GRASPED_GAP = 0.015  # m between the finger faces: less, and nothing is between them
OPEN_ENOUGH = 0.92  # finger opening (1 = open) at which the hand counts as open
OPEN, CLOSE = -1.0, 1.0


class PickAndPlaceXYExpert(ScriptedExpert):
    def _cylinder(self) -> np.ndarray:
        pos, _ = p.getBasePositionAndOrientation(self.env.cylinder, physicsClientId=self.env.client)
        return np.asarray(pos)

    def unsolvable_reason(self) -> str | None:
        cyl = self._cylinder()
        if self.off_table(cyl):
            return "cylinder off the table"
        if not self.within_reach(cyl[:2], 0.005):
            return "cylinder out of the gripper's reach"
        return None

    def clean_action(self) -> np.ndarray:
        env = self.env
        e = env.tcp_position[:2]
        cyl = self._cylinder()[:2]
        goal = self.goal_point(env._goal)[:2]
        openings = env.robot.finger_openings()
        opening = float(np.min(openings))
        # Held: both fingers touch it and it is between them (shut fingers can touch it from
        # one side, with no gap between them).
        if float(np.sum(openings)) * FINGER_TRAVEL > GRASPED_GAP and env.is_grasping():
            to_goal = goal - cyl
            if np.linalg.norm(to_goal) < 0.006:
                return np.array([0.0, 0.0, CLOSE])
            return np.array([*self.velocity_towards(e + to_goal, e), CLOSE])
        d = cyl - e
        closing = env.gripper_closed
        in_hand = abs(d[0]) < GRIP_X and abs(d[1]) < HOLD
        if closing and in_hand and opening > 0.1:
            # Fingers on their way in round the cylinder: keep closing, keep it centred in y.
            return np.array([0.0, *self.velocity_towards(cyl, e)[1:], CLOSE])
        if abs(d[0]) < LANE and abs(d[1]) < CENTRED and opening > OPEN_ENOUGH:
            return np.array([*self.velocity_towards(cyl, e), CLOSE])  # centred: close
        side = self._side(e, cyl, d)
        if opening < OPEN_ENOUGH and abs(d[1]) < LEVEL + 0.01:
            # The hand is (partly) shut next to the cylinder: open it while backing off in y.
            target = np.array([e[0], cyl[1] + side * (LEVEL + 0.015)])
            return np.array([*self.velocity_towards(target, e), OPEN])
        if abs(d[0]) < LANE and opening > OPEN_ENOUGH:
            return np.array([*self.velocity_towards(cyl, e), OPEN])  # in the lane: move in
        if abs(d[1]) > LEVEL:
            target = np.array(
                [cyl[0], cyl[1] + side * (LEVEL + 0.01)]
            )  # line up in x, off to one side
            return np.array([*self.velocity_towards(target, e), OPEN])
        # Level with the cylinder but outside the lane: back away in y first.
        target = np.array([e[0], cyl[1] + side * (LEVEL + 0.02)])
        return np.array([*self.velocity_towards(target, e), OPEN])

    def _side(self, e: np.ndarray, cyl: np.ndarray, d: np.ndarray) -> float:
        """The side of the cylinder (in y, +1 or -1) the hand approaches from."""
        side = 1.0 if d[1] <= 0 else -1.0
        low, high = self.task.position_low[1], self.task.position_high[1]
        stand_off = cyl[1] + side * (LEVEL + 0.02)
        if not low <= stand_off <= high:
            side = -side  # that side is out of the arm's reach: use the other one
        return side
