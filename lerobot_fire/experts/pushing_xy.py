"""Expert for PushingXY: go round the cube to the point behind it on the line to the goal, push."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from lerobot_fire.envs.tasks.pushing_xy import CUBE_HALF
from lerobot_fire.envs.ur10_urdf import ROD_RADIUS
from lerobot_fire.experts.base import ScriptedExpert

# Radius of the circle round a cube's centre that the rod keeps out of when it is not pushing.
CLEARANCE = CUBE_HALF * math.sqrt(2) + ROD_RADIUS + 0.008
ORBIT = CLEARANCE + 0.006  # the rod goes round the cube on this circle
MIN_ORBIT = CUBE_HALF * math.sqrt(2) + ROD_RADIUS + 0.003  # ... or this near the edge of its reach
STOP_DISTANCE = 0.07  # centre-to-centre distance at which pushing stops (success is < 0.085)
PUSH_LANE = 0.015  # |lateral offset| from the push line within which the rod pushes
GAP = 0.006  # the pre-push point is this far behind the cube's face


def _extent(direction_angle: float, yaw: float) -> float:
    """Half the width of a cube of yaw ``yaw`` measured along ``direction_angle``."""
    a = direction_angle - yaw
    return CUBE_HALF * (abs(math.cos(a)) + abs(math.sin(a)))


class PushingXYExpert(ScriptedExpert):
    def _scene(self):
        c = self.env.client
        cube, cube_orn = p.getBasePositionAndOrientation(self.env.cube, physicsClientId=c)
        goal, _ = p.getBasePositionAndOrientation(self.env.goal, physicsClientId=c)
        yaw = p.getEulerFromQuaternion(cube_orn)[2]
        return np.asarray(cube), yaw, np.asarray(goal)

    def unsolvable_reason(self) -> str | None:
        cube, yaw, goal_cube = self._scene()
        if self.off_table(cube):
            return "cube off the table"
        if self.goal_override is None and self.off_table(goal_cube):
            return "goal cube off the table"
        goal = self.goal_point(goal_cube)[:2]
        c = cube[:2]
        to_goal = goal - c
        dist = float(np.linalg.norm(to_goal))
        if dist < STOP_DISTANCE:
            return None
        u = to_goal / dist
        # Where the rod touches the cube's face behind it, at the start and the end of the push
        # (the push is a segment, the rod's reach a box, so the two ends settle it).
        behind = _extent(math.atan2(u[1], u[0]), yaw) + ROD_RADIUS
        start, end = c - u * behind, goal - u * (STOP_DISTANCE + behind)
        if not (self.within_reach(start) and self.within_reach(end)):
            return "the rod cannot get behind the cube (out of its reach)"
        return None

    def clean_action(self) -> np.ndarray:
        env = self.env
        e = env.tcp_position[:2]
        cube, yaw, goal_cube = self._scene()
        c, g = cube[:2], self.goal_point(goal_cube)[:2]
        to_goal = g - c
        dist = float(np.linalg.norm(to_goal))
        if dist < STOP_DISTANCE:
            return np.zeros(2)
        u = to_goal / dist
        n = np.array([-u[1], u[0]])
        rel = e - c
        s, lat = float(rel @ u), float(rel @ n)
        contact_s = -(_extent(math.atan2(u[1], u[0]), yaw) + ROD_RADIUS)

        if contact_s - 0.03 < s < contact_s + 0.02 and abs(lat) < PUSH_LANE:
            # Behind the cube and on the line: push through its centre, steering back onto the line.
            speed = float(np.clip((dist - STOP_DISTANCE) * 10.0, 0.5, 1.0))
            direction = u - 20.0 * lat * n
            return speed * direction / np.linalg.norm(direction)

        pre_push = c + u * (contact_s - GAP)
        target = self._route(e, c, pre_push)
        v = self.velocity_towards(target, e)
        if self.goal_override is None:
            v = v + self._repel(e, goal_cube[:2], target)
        peak = np.max(np.abs(v))
        return v / peak if peak > 1.0 else v

    def _route(self, e: np.ndarray, c: np.ndarray, target: np.ndarray) -> np.ndarray:
        """The next waypoint towards ``target`` that keeps the rod off the cube at ``c``."""
        rel = e - c
        r = float(np.linalg.norm(rel))
        if r < 1e-6:
            rel, r = np.array([0.0, -1e-6]), 1e-6
        here = math.atan2(rel[1], rel[0])
        there = math.atan2(target[1] - c[1], target[0] - c[0])
        delta = (there - here + math.pi) % (2 * math.pi) - math.pi
        if abs(delta) < math.radians(25):
            return target  # on the target's side of the cube: straight there
        if r >= CLEARANCE and not _segment_hits_disk(e, target, c, CLEARANCE):
            return target  # a clear line to it
        # Go round the cube on a circle (out to it first if too close), a bounded arc at a
        # time: the short way, unless the rod's reach cuts that arc closer to the cube.
        long_way = delta - math.copysign(2 * math.pi, delta)
        short_room, long_room = self._arc_room(c, here, delta), self._arc_room(c, here, long_way)
        if long_room > short_room + 0.004 and short_room < ORBIT:
            delta, room = long_way, long_room
        else:
            room = short_room
        step = math.copysign(min(abs(delta), math.radians(50)), delta if delta != 0 else 1.0)
        angle = here + step
        nominal = max(ORBIT, min(r, ORBIT + 0.02)) if r >= CLEARANCE else ORBIT + 0.01
        radius = max(MIN_ORBIT, min(nominal, room))
        waypoint = c + radius * np.array([math.cos(angle), math.sin(angle)])
        return np.clip(waypoint, self.task.position_low[:2], self.task.position_high[:2])

    def _arc_room(self, c: np.ndarray, start: float, sweep: float) -> float:
        """The largest radius at which an arc round ``c`` stays inside the rod's reach."""
        angles = start + np.linspace(0.0, sweep, max(2, int(abs(sweep) / math.radians(10)) + 1))
        dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        low = np.asarray(self.task.position_low[:2]) - c
        high = np.asarray(self.task.position_high[:2]) - c
        with np.errstate(divide="ignore", invalid="ignore"):
            reach = np.where(dirs > 1e-9, high / dirs, np.where(dirs < -1e-9, low / dirs, np.inf))
        return float(np.min(reach))

    def _repel(self, e: np.ndarray, obstacle: np.ndarray, target: np.ndarray) -> np.ndarray:
        """A push away from the goal cube when the rod is about to touch it on its way."""
        rel = e - obstacle
        r = float(np.linalg.norm(rel))
        if r > CLEARANCE or r < 1e-6:
            return np.zeros(2)
        return 0.8 * (CLEARANCE - r) / (CLEARANCE - CUBE_HALF - ROD_RADIUS) * rel / r


def _segment_hits_disk(a: np.ndarray, b: np.ndarray, centre: np.ndarray, radius: float) -> bool:
    ab = b - a
    length2 = float(ab @ ab)
    t = 0.0 if length2 < 1e-12 else float(np.clip((centre - a) @ ab / length2, 0.0, 1.0))
    closest = a + t * ab
    return float(np.linalg.norm(centre - closest)) < radius
