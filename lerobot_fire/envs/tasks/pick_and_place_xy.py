"""PickAndPlaceXY: grasp an upright cylinder at a fixed height and bring it onto a coaster."""

from __future__ import annotations

import numpy as np
import pybullet as p

from lerobot_fire.envs.base_env import TABLE_TOP_Z, FireTaskEnv, TaskSpec

CYLINDER_RADIUS = 0.033
CYLINDER_HEIGHT = 0.07
COASTER_XY = (0.80, -0.15)
# The goal point is where the cylinder's centre is when it stands on the coaster.
GOAL = (*COASTER_XY, TABLE_TOP_Z + CYLINDER_HEIGHT / 2)
CYLINDER_X_RANGE = (0.675, 0.925)
CYLINDER_Y_RANGE = (-0.05, 0.05)

SPEC = TaskSpec(
    name="PickAndPlaceXY-v0",
    horizon=70,
    tool="gripper",
    motion_axes=(0, 1),
    has_gripper=True,
    start_position=(0.80, 0.15, TABLE_TOP_Z + 0.035),
    position_low=(0.55, -0.30, 0.60),
    position_high=(1.05, 0.25, 0.80),
    success_radius=0.05,
    agent_pos_names=("ee_x", "ee_y", "grasp"),
    environment_state_names=("goal_x", "goal_y", "cylinder_x", "cylinder_y"),
    instruction="Pick up the green cylinder and place it on the coaster.",
    action_names=("vx", "vy", "gripper"),
)


class PickAndPlaceXYEnv(FireTaskEnv):
    spec_task = SPEC

    def _build_objects(self) -> None:
        c = self.client
        col = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=CYLINDER_RADIUS, height=CYLINDER_HEIGHT, physicsClientId=c
        )
        vis = p.createVisualShape(
            p.GEOM_CYLINDER,
            radius=CYLINDER_RADIUS,
            length=CYLINDER_HEIGHT,
            rgbaColor=(0.2, 0.75, 0.3, 1),
            physicsClientId=c,
        )
        self.cylinder = p.createMultiBody(0.03, col, vis, (0.8, 0.0, 1.0), physicsClientId=c)
        p.changeDynamics(
            self.cylinder, -1, lateralFriction=0.3, frictionAnchor=1, physicsClientId=c
        )
        coaster = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=(0.04, 0.04, 0.001),
            rgbaColor=(0.9, 0.85, 0.2, 1),
            physicsClientId=c,
        )
        self.coaster = p.createMultiBody(
            0, -1, coaster, (*COASTER_XY, TABLE_TOP_Z + 0.001), physicsClientId=c
        )
        self._goal = np.asarray(GOAL)

    def _randomize_objects(self, rng: np.random.Generator) -> None:
        x = rng.uniform(*CYLINDER_X_RANGE)
        y = rng.uniform(*CYLINDER_Y_RANGE)
        self.set_body_pose(self.cylinder, (x, y, TABLE_TOP_Z + CYLINDER_HEIGHT / 2), 0.0)

    def is_grasping(self) -> bool:
        c, robot = self.client, self.robot
        return all(
            len(p.getContactPoints(robot.body, self.cylinder, link, -1, physicsClientId=c)) > 0
            for link in robot.finger_links
        )

    def _observe_parts(self) -> tuple[np.ndarray, np.ndarray]:
        pos, _ = p.getBasePositionAndOrientation(self.cylinder, physicsClientId=self.client)
        self._cylinder_pos = np.asarray(pos)
        grasp = 1.0 if self.is_grasping() else -1.0
        agent = np.array([self._tcp_position[0], self._tcp_position[1], grasp])
        env = np.array([self._goal[0], self._goal[1], pos[0], pos[1]])
        return agent, env

    def task_distance(self) -> float:
        return float(np.linalg.norm(self._cylinder_pos - self._goal))
