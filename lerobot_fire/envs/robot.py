"""The UR10 in a PyBullet client: end-effector velocity control through the Jacobian, and the gripper."""

from __future__ import annotations

import numpy as np
import pybullet as p

try:  # LAPACK's SPD solver without NumPy's per-call wrapper cost (about 8 us, ten times a step)
    from scipy.linalg.lapack import dposv as _dposv
except ImportError:  # pragma: no cover - scipy comes with scikit-learn
    _dposv = None

from lerobot_fire.envs import ur10_urdf
from lerobot_fire.envs.rotations import quat_to_matrix, rotation_error

FINGER_FORCE = 40.0
FULL_CLOSE_TIME_S = 1.3
FINGER_SPEED = ur10_urdf.FINGER_TRAVEL / FULL_CLOSE_TIME_S
FINGER_GEAR_FORCE = 200.0  # N, the coupling that keeps the two fingers symmetric
DAMPING = 1e-4  # damped least squares, keeps joint speeds finite near singularities


class UR10:
    """A UR10 loaded into one physics client, driven by world-frame TCP twists.

    The hot path (``apply_twist``) is one call per physics step: joint states, the
    Jacobian, a 6x6 solve and one motor command. It avoids per-step allocation of
    Python objects where it can.
    """

    def __init__(self, client: int, tool: str, base_position: tuple[float, float, float]):
        self.client = client
        self.tool = tool
        self.body = p.loadURDF(
            str(ur10_urdf.urdf_path(tool)),
            basePosition=base_position,
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=client,
        )
        names = {}
        movable = []
        for j in range(p.getNumJoints(self.body, physicsClientId=client)):
            info = p.getJointInfo(self.body, j, physicsClientId=client)
            names[info[1].decode()] = j
            link_name = info[12].decode()
            names["link:" + link_name] = j
            if info[2] != p.JOINT_FIXED:
                movable.append(j)
        self.arm_joints = [names[n] for n in ur10_urdf.JOINT_NAMES]
        self.movable_joints = movable
        self.tcp_link = names["link:tcp"]
        self.has_gripper = tool == "gripper"
        self.finger_joints = (
            [names["left_finger_joint"], names["right_finger_joint"]] if self.has_gripper else []
        )
        self.finger_links = list(self.finger_joints)  # a joint's child link has the joint's index
        self._zeros = [0.0] * len(movable)
        self._speed_limits = np.asarray(ur10_urdf.JOINT_SPEED_LIMITS)
        self._forces = [float(f) * 10 for f in ur10_urdf.JOINT_EFFORT_LIMITS]
        self._eye6 = np.eye(6) * DAMPING
        for link in range(-1, p.getNumJoints(self.body, physicsClientId=client)):
            p.changeDynamics(
                self.body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=client
            )
        for link in self.finger_links:
            # The friction anchor stops the slow creep of a held object along the finger faces.
            p.changeDynamics(
                self.body,
                link,
                lateralFriction=2.0,
                spinningFriction=0.01,
                frictionAnchor=1,
                physicsClientId=client,
            )
        if self.has_gripper:
            # Couple the fingers, as a parallel gripper's linkage does: with two independent
            # position motors a held object walks towards one finger and sinks into it.
            gear = p.createConstraint(
                self.body,
                self.finger_joints[0],
                self.body,
                self.finger_joints[1],
                jointType=p.JOINT_GEAR,
                jointAxis=(1, 0, 0),
                parentFramePosition=(0, 0, 0),
                childFramePosition=(0, 0, 0),
                physicsClientId=client,
            )
            p.changeConstraint(
                gear, gearRatio=-1, erp=0.5, maxForce=FINGER_GEAR_FORCE, physicsClientId=client
            )

    # -- state -------------------------------------------------------------------------------
    def joint_positions(self) -> list[float]:
        return [
            s[0]
            for s in p.getJointStates(self.body, self.movable_joints, physicsClientId=self.client)
        ]

    def set_joint_positions(self, arm_q, finger_q: float | None = None) -> None:
        for j, q in zip(self.arm_joints, arm_q, strict=True):
            p.resetJointState(self.body, j, q, 0.0, physicsClientId=self.client)
        if self.has_gripper:
            width = ur10_urdf.FINGER_TRAVEL if finger_q is None else finger_q
            for j in self.finger_joints:
                p.resetJointState(self.body, j, width, 0.0, physicsClientId=self.client)

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        state = p.getLinkState(
            self.body, self.tcp_link, computeForwardKinematics=True, physicsClientId=self.client
        )
        return np.asarray(state[4]), np.asarray(state[5])

    def finger_openings(self) -> np.ndarray:
        """Each finger's opening in [0, 1]: 1 open, 0 closed."""
        states = p.getJointStates(self.body, self.finger_joints, physicsClientId=self.client)
        return np.array([s[0] for s in states]) / ur10_urdf.FINGER_TRAVEL

    # -- control -----------------------------------------------------------------------------
    def solve_ik(self, position, orientation, rest_pose) -> list[float]:
        """Joint angles for a TCP pose, by PyBullet's damped IK refined with our own Jacobian steps."""
        self.set_joint_positions(rest_pose)
        for _ in range(200):
            q = p.calculateInverseKinematics(
                self.body,
                self.tcp_link,
                position,
                orientation,
                restPoses=list(rest_pose) + [0.0] * (len(self.movable_joints) - 6),
                maxNumIterations=200,
                residualThreshold=1e-8,
                physicsClientId=self.client,
            )
            self.set_joint_positions(q[:6])
            pos, orn = self.tcp_pose()
            err = np.linalg.norm(pos - np.asarray(position)) + np.linalg.norm(
                rotation_error(quat_to_matrix(orientation), quat_to_matrix(orn))
            )
            if err < 1e-6:
                break
        return list(q[:6])

    def apply_twist(self, twist: np.ndarray) -> None:
        """Command joint velocities that move the TCP with ``twist`` (vx, vy, vz, wx, wy, wz, world)."""
        q = [
            s[0]
            for s in p.getJointStates(self.body, self.movable_joints, physicsClientId=self.client)
        ]
        lin, ang = p.calculateJacobian(
            self.body,
            self.tcp_link,
            (0.0, 0.0, 0.0),
            q,
            self._zeros,
            self._zeros,
            physicsClientId=self.client,
        )
        jac = np.array((*lin, *ang))[:, :6]
        # Damped least squares: qd = J^T (J J^T + lambda I)^-1 v (the matrix is positive definite).
        a = jac @ jac.T + self._eye6
        info = 1
        if _dposv is not None:
            _, y, info = _dposv(a, twist)
        if info != 0:
            y = np.linalg.solve(a, twist)
        qd = jac.T @ y
        peak = (np.abs(qd) / self._speed_limits).max()
        if peak > 1.0:
            qd = qd / peak
        p.setJointMotorControlArray(
            self.body,
            self.arm_joints,
            p.VELOCITY_CONTROL,
            targetVelocities=qd.tolist(),
            forces=self._forces,
            physicsClientId=self.client,
        )

    def command_gripper(self, close: bool) -> None:
        target = 0.0 if close else ur10_urdf.FINGER_TRAVEL
        for j in self.finger_joints:
            p.setJointMotorControl2(
                self.body,
                j,
                p.POSITION_CONTROL,
                targetPosition=target,
                force=FINGER_FORCE,
                maxVelocity=FINGER_SPEED,
                physicsClientId=self.client,
            )
