"""Expert for PickAndPlaceXY: bring the open fingers round the cylinder along y, close, drag it home."""

from __future__ import annotations

import numpy as np

from lerobot_fire.envs.tasks.pick_and_place_xy import CYLINDER_RADIUS
from lerobot_fire.envs.ur10_urdf import FINGER_SIZE
from lerobot_fire.experts.base import ScriptedExpert

LANE = 0.01  # |dx| below which the cylinder passes between the open fingers
LEVEL = CYLINDER_RADIUS + FINGER_SIZE[1] / 2 + 0.012  # |dy| beyond which the fingers pass the cylinder
CENTRED = 0.006
OPEN, CLOSE = -1.0, 1.0


class PickAndPlaceXYExpert(ScriptedExpert):
    def clean_action(self) -> np.ndarray:
        env = self.env
        e = env.tcp_position[:2]
        cyl = env.body_pose(env.cylinder)[0][:2]
        goal = env._goal[:2]
        if env.is_grasping():
            to_goal = goal - cyl
            if np.linalg.norm(to_goal) < 0.008:
                return np.array([0.0, 0.0, CLOSE])
            return np.array([*self.velocity_towards(e + to_goal, e), CLOSE])
        d = cyl - e
        opening = float(np.min(env.robot.finger_openings()))
        if abs(d[0]) < LANE and abs(d[1]) < CENTRED:
            return np.array([0.0, 0.0, CLOSE])  # centred between the fingers: close
        if abs(d[0]) < LANE:
            if abs(d[1]) < LEVEL + 0.01 and opening < 0.9:
                return np.array([0.0, 0.0, OPEN])  # wait for the fingers to open before moving in
            return np.array([*self.velocity_towards(cyl, e), OPEN])
        side = 1.0 if d[1] <= 0 else -1.0  # the side of the cylinder (in y) the gripper is on
        if abs(d[1]) > LEVEL:
            target = np.array([cyl[0], cyl[1] + side * (LEVEL + 0.01)])  # line up in x, off to one side
            return np.array([*self.velocity_towards(target, e), OPEN])
        # Level with the cylinder but outside the lane: back away in y first.
        target = np.array([e[0], cyl[1] + side * (LEVEL + 0.02)])
        return np.array([*self.velocity_towards(target, e), OPEN])

