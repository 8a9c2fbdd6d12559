"""Expert for PushingXY: get behind the cube on the line to the goal, then push through its centre."""

from __future__ import annotations

import math

import numpy as np

from lerobot_fire.envs.rotations import planar_yaw, quat_to_matrix
from lerobot_fire.envs.tasks.pushing_xy import CUBE_HALF
from lerobot_fire.envs.ur10_urdf import ROD_RADIUS
from lerobot_fire.experts.base import ScriptedExpert

CLEARANCE = CUBE_HALF * math.sqrt(2) + ROD_RADIUS + 0.02  # circle around the cube the rod keeps out of
STOP_DISTANCE = 0.07  # centre-to-centre distance at which pushing stops (success is < 0.085)


class PushingXYExpert(ScriptedExpert):
    def clean_action(self) -> np.ndarray:
        env = self.env
        e = env.tcp_position[:2]
        cube, cube_orn = env.body_pose(env.cube)
        goal, _ = env.body_pose(env.goal)
        c, g = cube[:2], goal[:2]
        to_goal = g - c
        dist = float(np.linalg.norm(to_goal))
        if dist < STOP_DISTANCE:
            return np.zeros(2)
        u = to_goal / dist
        n = np.array([-u[1], u[0]])
        rel = e - c
        s, lat = float(rel @ u), float(rel @ n)
        yaw = planar_yaw(quat_to_matrix(cube_orn))
        angle = math.atan2(u[1], u[0]) - yaw
        extent = CUBE_HALF * (abs(math.cos(angle)) + abs(math.sin(angle)))
        contact_s = -(extent + ROD_RADIUS)

        if s < contact_s + 0.025 and s > -CLEARANCE - 0.05 and abs(lat) < 0.012:
            # Behind the cube and on the line: push through the centre, steering back onto the line.
            speed = float(np.clip((dist - STOP_DISTANCE) * 12.0, 0.35, 1.0))
            direction = u - 25.0 * lat * n
            return speed * direction / np.linalg.norm(direction)
        side = 1.0 if lat >= 0 else -1.0
        if s > -0.7 * CLEARANCE:
            if abs(lat) < CLEARANCE:
                target = c + n * side * CLEARANCE + u * max(s, -0.7 * CLEARANCE)  # step out sideways
            else:
                target = c + n * side * CLEARANCE - u * CLEARANCE  # go round, behind the cube
        else:
            target = c + u * (contact_s - 0.01)  # the pre-push point on the line
        return self.velocity_towards(target, e)
