"""Small rotation helpers on NumPy arrays (quaternions are xyzw, as PyBullet's)."""

from __future__ import annotations

import math

import numpy as np


def quat_to_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_multiply(a, b) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conjugate(q) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def canonical_quat(q) -> np.ndarray:
    """The same rotation with w >= 0, so that an observation has one value per rotation."""
    q = np.asarray(q, dtype=np.float64)
    return -q if q[3] < 0 else q


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def quat_from_rotvec(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """The quaternion (xyzw) of a rotation vector (axis times angle), on Python floats."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return (0.5 * rx, 0.5 * ry, 0.5 * rz, 1.0)
    k = math.sin(0.5 * angle) / angle
    return (k * rx, k * ry, k * rz, math.cos(0.5 * angle))


def quat_mul(a, b) -> tuple[float, float, float, float]:
    """``a * b`` (xyzw) on Python floats: first ``b``, then ``a``."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_rotvec_between(target, current) -> tuple[float, float, float]:
    """World-frame rotation vector that turns ``current`` into ``target`` (quaternions, xyzw).

    The same as ``rotation_error`` on the matrices, the short way round, on Python floats.
    """
    cx, cy, cz, cw = current
    x, y, z, w = quat_mul(target, (-cx, -cy, -cz, cw))
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """World-frame rotation vector that turns ``current`` into ``target`` (both 3x3)."""
    r = target @ current.T
    cos_angle = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = math.acos(cos_angle)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    sin_angle = math.sin(angle)
    if sin_angle < 1e-6:
        if angle < 1e-3:
            return 0.5 * axis  # small angle: the skew part is the rotation vector
        # Near pi: axis from the diagonal.
        diag = np.sqrt(np.clip((np.diag(r) + 1.0) / 2.0, 0.0, None))
        k = int(np.argmax(diag))
        axis = r[:, k] + np.eye(3)[k]
        return angle * axis / np.linalg.norm(axis)
    return angle * axis / (2.0 * sin_angle)


def planar_yaw(rotation: np.ndarray) -> float:
    """Yaw of a body's x axis projected on the world's xy plane."""
    return math.atan2(rotation[1, 0], rotation[0, 0])


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
