"""Builds the UR10 URDF (primitive shapes, published DH kinematics and masses) with a tool.

The generated files live in ``lerobot_fire/assets/`` and are committed; ``python -m
lerobot_fire.envs.ur10_urdf`` rewrites them and a test checks they are up to date.
"""

from __future__ import annotations

import math
from pathlib import Path

ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets"

# Universal Robots' DH table for the UR10 (metres, radians).
DH_D = (0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922)
DH_A = (0.0, -0.612, -0.5723, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
LINK_MASSES = (7.1, 12.7, 4.27, 2.0, 2.0, 0.365)
JOINT_SPEED_LIMITS = tuple(math.radians(v) for v in (120, 120, 180, 180, 180, 180))
JOINT_EFFORT_LIMITS = (330.0, 330.0, 150.0, 56.0, 56.0, 56.0)
JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)

# Tools. Frames: tool z points out of the flange; the TCP frame has the flange's orientation.
ROD_RADIUS = 0.01
ROD_LENGTH = 0.115
PALM_SIZE = (0.16, 0.04, 0.03)
FINGER_SIZE = (0.015, 0.03, 0.07)  # thickness (closing axis), width, length
FINGER_TRAVEL = 0.055  # each finger's inner face moves from 0 (closed) to this offset from centre
TCP_ABOVE_FINGERTIPS = 0.01
GRIPPER_TCP_Z = PALM_SIZE[2] + FINGER_SIZE[2] - TCP_ABOVE_FINGERTIPS


def _fmt(values: tuple[float, ...]) -> str:
    return " ".join(f"{v:.12g}" for v in values)  # 12 digits: pi/2 to 1e-12, not 4e-6


def _cylinder_inertia(mass: float, radius: float, length: float) -> tuple[float, float, float]:
    side = mass * (3 * radius**2 + length**2) / 12
    return side, side, mass * radius**2 / 2


def _box_inertia(mass: float, size: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, z = size
    return mass * (y**2 + z**2) / 12, mass * (x**2 + z**2) / 12, mass * (x**2 + y**2) / 12


def _inertial(mass: float, xyz: tuple[float, ...], rpy: tuple[float, ...], diag) -> str:
    ixx, iyy, izz = diag
    return (
        f'    <inertial><origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/><mass value="{mass:.6g}"/>'
        f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>'
        "</inertial>\n"
    )


def _shape(kind: str, geometry: str, xyz, rpy, material: str | None = None) -> str:
    mat = f'<material name="{material}"/>' if material else ""
    return (
        f'    <{kind}><origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>'
        f"<geometry>{geometry}</geometry>{mat}</{kind}>\n"
    )


def _link(name: str, mass: float, geometry: str, xyz, rpy, inertia, material: str) -> str:
    return (
        f'  <link name="{name}">\n'
        + _inertial(mass, xyz, rpy, inertia)
        + _shape("visual", geometry, xyz, rpy, material)
        + _shape("collision", geometry, xyz, rpy)
        + "  </link>\n"
    )


def _dummy_link(name: str) -> str:
    return (
        f'  <link name="{name}">\n'
        + _inertial(0.001, (0, 0, 0), (0, 0, 0), (1e-6,) * 3)
        + "  </link>\n"
    )


def _joint(name, kind, parent, child, xyz, rpy, axis=None, limit=None) -> str:
    out = f'  <joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
    out += f'<origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>'
    if axis is not None:
        out += f'<axis xyz="{_fmt(axis)}"/>'
    if limit is not None:
        lower, upper, effort, velocity = limit
        out += f'<limit lower="{lower:.12g}" upper="{upper:.12g}" effort="{effort:.6g}" velocity="{velocity:.12g}"/>'
    return out + "</joint>\n"


def _arm_links() -> str:
    """Links 1-6 as cylinders along each DH segment; joint i+1 sits at the end of link i."""
    radii = (0.075, 0.06, 0.05, 0.045, 0.045, 0.04)
    parts = []
    for i in range(6):
        r, m = radii[i], LINK_MASSES[i]
        if DH_A[i] != 0.0:  # segment along the link's x axis (upper arm, forearm)
            length = abs(DH_A[i])
            xyz, rpy = (DH_A[i] / 2, 0.0, 0.0), (0.0, math.pi / 2, 0.0)
        else:  # segment along the link's z axis
            length = DH_D[i]
            xyz, rpy = (0.0, 0.0, DH_D[i] / 2), (0.0, 0.0, 0.0)
        geom = f'<cylinder radius="{r}" length="{length:.6g}"/>'
        ixx, iyy, izz = _cylinder_inertia(m, r, length)
        parts.append(_link(f"link{i + 1}", m, geom, xyz, rpy, (ixx, iyy, izz), "grey"))
    return "".join(parts)


def _arm_joints() -> str:
    parts = []
    for i in range(6):
        if i == 0:
            xyz, rpy = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        else:  # the fixed part of the previous DH transform: Trans_z(d) Trans_x(a) Rot_x(alpha)
            xyz, rpy = (DH_A[i - 1], 0.0, DH_D[i - 1]), (DH_ALPHA[i - 1], 0.0, 0.0)
        limit = (-2 * math.pi, 2 * math.pi, JOINT_EFFORT_LIMITS[i], JOINT_SPEED_LIMITS[i])
        parent = "base_link" if i == 0 else f"link{i}"
        parts.append(
            _joint(JOINT_NAMES[i], "revolute", parent, f"link{i + 1}", xyz, rpy, (0, 0, 1), limit)
        )
    # Flange: the last DH transform (d6 along z).
    parts.append(
        _joint("flange_joint", "fixed", "link6", "tool0", (0.0, 0.0, DH_D[5]), (0.0, 0.0, 0.0))
    )
    return "".join(parts)


def _rod_tool() -> str:
    geom = f'<cylinder radius="{ROD_RADIUS}" length="{ROD_LENGTH}"/>'
    inertia = _cylinder_inertia(0.1, ROD_RADIUS, ROD_LENGTH)
    return (
        _link("rod", 0.1, geom, (0, 0, ROD_LENGTH / 2), (0, 0, 0), inertia, "orange")
        + _joint("rod_joint", "fixed", "tool0", "rod", (0, 0, 0), (0, 0, 0))
        + _dummy_link("tcp")
        + _joint("tcp_joint", "fixed", "rod", "tcp", (0, 0, ROD_LENGTH), (0, 0, 0))
    )


def _gripper_tool() -> str:
    palm_geom = f'<box size="{_fmt(PALM_SIZE)}"/>'
    palm = _link(
        "palm",
        0.3,
        palm_geom,
        (0, 0, PALM_SIZE[2] / 2),
        (0, 0, 0),
        _box_inertia(0.3, PALM_SIZE),
        "dark",
    )
    out = palm + _joint("palm_joint", "fixed", "tool0", "palm", (0, 0, 0), (0, 0, 0))
    t, w, length = FINGER_SIZE
    finger_geom = f'<box size="{_fmt(FINGER_SIZE)}"/>'
    for side, sign in (("left", -1.0), ("right", 1.0)):
        # The finger frame sits on its inner face; the joint value is the face's offset from centre.
        out += _link(
            f"{side}_finger",
            0.05,
            finger_geom,
            (sign * t / 2, 0, length / 2),
            (0, 0, 0),
            _box_inertia(0.05, FINGER_SIZE),
            "dark",
        )
        out += _joint(
            f"{side}_finger_joint",
            "prismatic",
            "palm",
            f"{side}_finger",
            (0, 0, PALM_SIZE[2]),
            (0, 0, 0),
            (sign, 0, 0),
            (0.0, FINGER_TRAVEL, 40.0, 0.2),
        )
    out += _dummy_link("tcp")
    out += _joint("tcp_joint", "fixed", "palm", "tcp", (0, 0, GRIPPER_TCP_Z), (0, 0, 0))
    return out


def build_urdf(tool: str) -> str:
    """The URDF text for the UR10 with ``tool`` in {"rod", "gripper"}."""
    tools = {"rod": _rod_tool, "gripper": _gripper_tool}
    if tool not in tools:
        raise ValueError(f"Unknown tool {tool!r}; expected one of {sorted(tools)}.")
    base_geom = '<cylinder radius="0.08" length="0.05"/>'
    return (
        f'<?xml version="1.0"?>\n<!-- Generated by lerobot_fire.envs.ur10_urdf; do not edit. -->\n'
        f'<robot name="ur10_{tool}">\n'
        '  <material name="grey"><color rgba="0.7 0.7 0.72 1"/></material>\n'
        '  <material name="dark"><color rgba="0.2 0.2 0.22 1"/></material>\n'
        '  <material name="orange"><color rgba="0.95 0.55 0.1 1"/></material>\n'
        + _link("base_link", 4.0, base_geom, (0, 0, 0.025), (0, 0, 0), (0.01, 0.01, 0.01), "dark")
        + _arm_links()
        + _dummy_link("tool0")
        + _arm_joints()
        + tools[tool]()
        + "</robot>\n"
    )


def urdf_path(tool: str) -> Path:
    return ASSETS_DIR / f"ur10_{tool}.urdf"


def write_all() -> list[Path]:
    ASSETS_DIR.mkdir(parents=True, exist_ok=True)
    paths = []
    for tool in ("rod", "gripper"):
        path = urdf_path(tool)
        path.write_text(build_urdf(tool))
        paths.append(path)
    return paths


if __name__ == "__main__":
    for written in write_all():
        print(written)
