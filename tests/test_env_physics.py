"""Physics of the three tasks: still when idle, limits, speeds, grasps, pushing, and the URDF."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pytest
from conftest import TASK_FACTS

from lerobot_fire.envs import ur10_urdf
from lerobot_fire.envs.base_env import TABLE_TOP_Z
from lerobot_fire.envs.rotations import planar_yaw, quat_to_matrix, rotation_error
from lerobot_fire.envs.tasks.pick_and_place_6dof import BLOCK_HALF
from lerobot_fire.envs.tasks.pick_and_place_xy import CYLINDER_HEIGHT
from lerobot_fire.envs.tasks.pushing_xy import CUBE_HALF

TASKS = list(TASK_FACTS)
LINEAR_SPEED = 0.25  # m/s at action 1
ANGULAR_SPEED = 1.0  # rad/s at action 1


def _objects(u) -> list[int]:
    return [getattr(u, name) for name in ("cube", "goal", "cylinder", "block") if hasattr(u, name)]


def _park_objects(u) -> None:
    """Move the task's objects to a corner of the table, out of the arm's way."""
    for i, body in enumerate(_objects(u)):
        half = p.getAABB(body, physicsClientId=u.client)
        height = half[1][2] - half[0][2]
        u.set_body_pose(body, (0.40 + 0.1 * i, 0.33, TABLE_TOP_Z + height / 2))


def _tcp_in_tool_frame(u, body) -> np.ndarray:
    pos, _ = u.body_pose(body)
    return quat_to_matrix(u.tcp_orientation).T @ (pos - u.tcp_position)


class PhysicsStepRecorder:
    """Calls ``fn()`` after every ``p.stepSimulation`` (all 10 per control step)."""

    def __init__(self, monkeypatch, fn):
        self.records = []
        original = p.stepSimulation

        def step(*args, **kwargs):
            out = original(*args, **kwargs)
            self.records.append(fn())
            return out

        monkeypatch.setattr(p, "stepSimulation", step)


# -- idle -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("seed", [0, 1])
def test_zero_action_keeps_everything_still(task, seed, make_task_env):
    env = make_task_env(task)
    u = env.unwrapped
    env.reset(seed=seed)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    start_tcp, start_rot = u.tcp_position, quat_to_matrix(u.tcp_orientation)
    start_objects = [u.body_pose(b) for b in _objects(u)]
    worst_tcp = worst_rot = worst_obj = worst_obj_rot = 0.0
    for _ in range(50):
        env.step(zero)
        worst_tcp = max(worst_tcp, np.abs(u.tcp_position - start_tcp).max())
        worst_rot = max(
            worst_rot, np.linalg.norm(rotation_error(start_rot, quat_to_matrix(u.tcp_orientation)))
        )
        for body, (pos0, orn0) in zip(_objects(u), start_objects, strict=True):
            pos, orn = u.body_pose(body)
            worst_obj = max(worst_obj, np.abs(pos - pos0).max())
            err = rotation_error(quat_to_matrix(orn0), quat_to_matrix(orn))
            worst_obj_rot = max(worst_obj_rot, np.linalg.norm(err))
    assert worst_tcp < 1e-4, f"TCP moved {worst_tcp:.2e} m with zero action"
    assert worst_rot < 1e-3, f"TCP turned {worst_rot:.2e} rad with zero action"
    assert worst_obj < 1e-4, f"an object moved {worst_obj:.2e} m with zero action"
    assert worst_obj_rot < 1e-3, f"an object turned {worst_obj_rot:.2e} rad with zero action"


# -- commanded motion -----------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
def test_commanded_velocity_is_tracked(task, make_task_env):
    env = make_task_env(task)
    u = env.unwrapped
    env.reset(seed=0)
    _park_objects(u)
    n_action = env.action_space.shape[0]
    start = u.tcp_position
    action = np.zeros(n_action, dtype=np.float32)
    if u.task.has_gripper:
        action[-1] = -1.0
    action[0], action[1] = 1.0, -0.5  # +x at full speed, -y at half speed
    for _ in range(4):
        env.step(action)
    moved = u.tcp_position - start
    expected = np.array([LINEAR_SPEED, -0.5 * LINEAR_SPEED, 0.0]) * 0.4
    np.testing.assert_allclose(moved, expected, atol=0.004)


def test_6dof_rotation_command_is_tracked(make_task_env):
    env = make_task_env("PickAndPlace6Dof-v0")
    u = env.unwrapped
    env.reset(seed=0)
    start_pos, start_rot = u.tcp_position, quat_to_matrix(u.tcp_orientation)
    for _ in range(5):
        env.step(np.array([0, 0, 0, 0, 0, 1.0, -1.0], dtype=np.float32))
    turned = rotation_error(quat_to_matrix(u.tcp_orientation), start_rot)  # world frame
    np.testing.assert_allclose(turned, (0.0, 0.0, 0.5 * ANGULAR_SPEED), atol=0.01)
    np.testing.assert_allclose(u.tcp_position, start_pos, atol=1e-3)  # turned about the TCP


@pytest.mark.parametrize("task", ["PushingXY-v0", "PickAndPlaceXY-v0"])
def test_xy_tasks_hold_height_and_orientation(task, make_task_env, random_actions):
    env = make_task_env(task)
    u = env.unwrapped
    env.reset(seed=0)
    _park_objects(u)
    z0, rot0 = u.tcp_position[2], quat_to_matrix(u.tcp_orientation)
    for action in np.sign(random_actions(env.action_space.shape[0], 40, seed=3)):
        env.step(action)
        assert abs(u.tcp_position[2] - z0) < 1e-3
        assert np.linalg.norm(rotation_error(rot0, quat_to_matrix(u.tcp_orientation))) < 0.01


# -- limits ---------------------------------------------------------------------------------------
def _full_speed_patterns(task: str) -> list[np.ndarray]:
    """Full-speed sign patterns, each held long enough to reach a limit."""
    n_action = TASK_FACTS[task][3]
    n_motion = 2 if n_action < 7 else 3
    patterns = []
    for code in range(2**n_motion):
        signs = np.array([1.0 if code >> k & 1 else -1.0 for k in range(n_motion)])
        action = np.zeros(n_action, dtype=np.float32)
        action[:n_motion] = signs
        if n_action == 7:
            action[5] = signs[0]  # turn about the vertical at full speed too
        if n_action != 2:
            action[-1] = -1.0  # open
        patterns.append(action)
    return patterns


@pytest.mark.parametrize("task", TASKS)
def test_position_limits_hold_at_full_speed(task, make_task_env):
    env = make_task_env(task)
    u = env.unwrapped
    env.reset(seed=0)
    _park_objects(u)
    low, high = np.asarray(u.task.position_low), np.asarray(u.task.position_high)
    free = np.zeros(3, dtype=bool)
    free[[a for a in u.task.motion_axes if a < 3]] = True
    reached_low, reached_high = np.full(3, np.inf), np.full(3, -np.inf)
    worst = -np.inf
    for action in _full_speed_patterns(task):
        for _ in range(25):  # 2.5 s at 0.25 m/s: further than any workspace is wide
            env.step(action)
            pos = u.tcp_position
            worst = max(worst, np.max(pos - high), np.max(low - pos))
            reached_low, reached_high = np.minimum(reached_low, pos), np.maximum(reached_high, pos)
    assert worst < 1e-3, f"the TCP went {worst * 1000:.1f} mm past a position limit"
    # the test did drive the TCP onto every limit of every axis it may move along
    np.testing.assert_allclose(reached_low[free], low[free], atol=2e-3)
    np.testing.assert_allclose(reached_high[free], high[free], atol=2e-3)


def _joint_speed_actions(task: str) -> np.ndarray:
    """Full-speed sign patterns, each held for 0.8 s then reversed (so the pose stays sane)."""
    n_action = TASK_FACTS[task][3]
    signs = np.sign(np.random.default_rng(0).uniform(-1, 1, size=(8, n_action))).astype(np.float32)
    actions = []
    for forward in signs:
        back = -forward
        if n_action == 7:
            forward[2] = back[2] = 1.0  # stay at the top, clear of table and plate while tilting
        if n_action != 2:
            back[-1] = forward[-1]
        actions += [forward] * 8 + [back] * 8
    return np.array(actions)


@pytest.mark.parametrize("task", TASKS)
def test_joint_speeds_stay_within_urdf_limits(task, make_task_env, monkeypatch):
    env = make_task_env(task)
    u = env.unwrapped
    env.reset(seed=0)
    _park_objects(u)
    robot, client = u.robot, u.client
    limits = np.array(
        [p.getJointInfo(robot.body, j, physicsClientId=client)[11] for j in robot.arm_joints]
    )
    np.testing.assert_allclose(limits, np.radians([120, 120, 180, 180, 180, 180]), rtol=1e-9)
    rec = PhysicsStepRecorder(
        monkeypatch,
        lambda: [
            s[1] for s in p.getJointStates(robot.body, robot.arm_joints, physicsClientId=client)
        ],
    )
    actions = _joint_speed_actions(task)
    contacts = 0
    for action in actions:
        env.step(action)
        contacts += len(p.getContactPoints(bodyA=robot.body, physicsClientId=client))
    assert contacts == 0  # free motion: no collision may excuse a speed
    ratio = np.abs(np.array(rec.records)) / limits
    assert len(rec.records) == 10 * len(actions)  # every physics step was checked
    assert ratio.max() <= 1.03, f"a joint reached {ratio.max():.2f} x its speed limit"
    if task == "PickAndPlace6Dof-v0":
        # turning and moving at full speed asks for more than the joints may give, so this run
        # does test the speed limit (if this fails, find a run that reaches it again)
        assert ratio.max() > 0.95


# -- grasping -------------------------------------------------------------------------------------
def test_pick_and_place_xy_grasp_holds_at_full_speed(make_task_env):
    env = make_task_env("PickAndPlaceXY-v0")
    u = env.unwrapped
    env.reset(seed=0)
    tcp = u.tcp_position
    u.set_body_pose(u.cylinder, (tcp[0], tcp[1], TABLE_TOP_Z + CYLINDER_HEIGHT / 2))
    for _ in range(15):  # close (1.3 s for a full close)
        obs, *_ = env.step(np.array([0.0, 0.0, 1.0], dtype=np.float32))
    assert obs["agent_pos"][2] == 1.0, "both fingers should touch the cylinder"
    held = _tcp_in_tool_frame(u, u.cylinder)
    assert np.linalg.norm(held[:2]) < 0.01  # it is between the fingers
    worst = 0.0
    moves = [(1, 0), (-1, 0), (0, -1), (0, 1), (1, -1), (-1, 1), (1, 1), (-1, -1)] * 2
    for vx, vy in moves:  # back and forth at full speed, sudden reversals included
        for _ in range(6):
            obs, *_ = env.step(np.array([vx, vy, 1.0], dtype=np.float32))
            assert obs["agent_pos"][2] == 1.0, "the grasp was lost"
            worst = max(worst, np.linalg.norm(_tcp_in_tool_frame(u, u.cylinder) - held))
    assert np.ptp(np.array([m[0] for m in moves])) > 0  # the arm really moved
    assert worst < 5e-3, f"the cylinder slipped {worst * 1000:.1f} mm in the gripper"
    upright = quat_to_matrix(u.body_pose(u.cylinder)[1])[2, 2]
    assert upright > math.cos(math.radians(5))


def _grasp_block(env) -> None:
    """Put the block under the open gripper (across the fingers), go down and close."""
    u = env.unwrapped
    tcp = u.tcp_position
    u.set_body_pose(u.block, (tcp[0], tcp[1], TABLE_TOP_Z + BLOCK_HALF[2]), math.pi / 2)
    target = np.array([tcp[0], tcp[1], TABLE_TOP_Z + BLOCK_HALF[2]])
    for _ in range(15):
        v = np.clip(8.0 * (target - u.tcp_position) / LINEAR_SPEED, -1, 1)
        env.step(np.array([*v, 0, 0, 0, -1.0], dtype=np.float32))
    assert np.linalg.norm(u.tcp_position - target) < 2e-3
    for _ in range(15):
        env.step(np.array([0, 0, 0, 0, 0, 0, 1.0], dtype=np.float32))
    for _ in range(6):
        env.step(np.array([0, 0, 1.0, 0, 0, 0, 1.0], dtype=np.float32))


def _touching_both_fingers(u, body) -> bool:
    return all(
        p.getContactPoints(u.robot.body, body, link, -1, physicsClientId=u.client)
        for link in u.robot.finger_links
    )


def test_pick_and_place_6dof_grasp_holds_at_full_speed(make_task_env):
    env = make_task_env("PickAndPlace6Dof-v0")
    u = env.unwrapped
    env.reset(seed=0)
    _grasp_block(env)
    assert u.body_pose(u.block)[0][2] > TABLE_TOP_Z + BLOCK_HALF[2] + 0.1, (
        "the block was not lifted"
    )
    held = _tcp_in_tool_frame(u, u.block)
    worst = 0.0
    moves = [
        (1, 0, 0),
        (-1, 0, 0),
        (0, -1, 0),
        (0, 1, 0),
        (1, -1, -1),
        (-1, 1, 1),
        (0, 0, -1),
        (0, 0, 1),
    ]
    for move in moves * 2:
        for _ in range(6):
            env.step(np.array([*move, 0, 0, 0, 1.0], dtype=np.float32))
            worst = max(worst, np.linalg.norm(_tcp_in_tool_frame(u, u.block) - held))
    for turn in (1.0, -1.0):  # and turning about the vertical at full speed
        for _ in range(10):
            env.step(np.array([0, 0, 0, 0, 0, turn, 1.0], dtype=np.float32))
            worst = max(worst, np.linalg.norm(_tcp_in_tool_frame(u, u.block) - held))
    assert _touching_both_fingers(u, u.block)
    assert worst < 5e-3, f"the block slipped {worst * 1000:.1f} mm in the gripper"
    # opening lets it go: it falls back onto the table
    for _ in range(15):
        env.step(np.array([0, 0, 0, 0, 0, 0, -1.0], dtype=np.float32))
    assert u.body_pose(u.block)[0][2] < TABLE_TOP_Z + BLOCK_HALF[2] + 0.01


def test_snapshot_restore_across_a_grasp(make_task_env, rollout, same_trajectory):
    """Restoring must also undo contacts made after the snapshot (the fingers on the block)."""
    env = make_task_env("PickAndPlace6Dof-v0")
    u = env.unwrapped
    env.reset(seed=0)
    _grasp_block(env)
    snap = u.snapshot()
    future = np.tile(np.array([0, 0.5, -0.3, 0, 0, 0.2, 1.0], dtype=np.float32), (12, 1))
    first = rollout(env, future, reset=False)
    u.restore(snap)
    rollout(
        env, np.tile(np.array([0, 0, 0, 0, 0, 0, -1.0], dtype=np.float32), (12, 1)), reset=False
    )
    u.restore(snap)
    same_trajectory(first, rollout(env, future, reset=False))
    u.release(snap)


# -- pushing --------------------------------------------------------------------------------------
def _rod_depth_in_cube(rod_xy, cube_xy, cube_yaw) -> float:
    """How far the rod's surface is inside the cube's square (negative: the gap between them)."""
    c, s_ = math.cos(cube_yaw), math.sin(cube_yaw)
    dx, dy = rod_xy[0] - cube_xy[0], rod_xy[1] - cube_xy[1]
    local = np.abs([c * dx + s_ * dy, -s_ * dx + c * dy])  # the rod centre in the cube's frame
    outside = np.maximum(local - CUBE_HALF, 0.0)
    if np.any(outside > 0):
        return ur10_urdf.ROD_RADIUS - float(np.linalg.norm(outside))
    return ur10_urdf.ROD_RADIUS + float(np.min(CUBE_HALF - local))  # the centre is inside


@pytest.mark.parametrize(
    ("cube_xy", "yaw", "action"),
    [
        ((0.75, -0.20), 0.0, (0.0, 1.0)),  # face on
        ((0.75, -0.20), math.pi / 4, (0.0, 1.0)),  # onto an edge: the cube slides off sideways
        ((0.78, -0.20), 0.3, (0.3, 1.0)),  # off centre, at an angle
        ((0.70, -0.30), 0.2, (1.0, 0.0)),  # along x
    ],
)
def test_rod_pushes_the_cube_without_passing_through(
    cube_xy, yaw, action, make_task_env, monkeypatch
):
    env = make_task_env("PushingXY-v0")
    u = env.unwrapped
    env.reset(seed=0)
    if action[0] == 1.0:  # start left of the cube for a push along +x
        for _ in range(6):
            env.step(np.array([-1.0, 0.0], dtype=np.float32))
    u.set_body_pose(u.cube, (*cube_xy, TABLE_TOP_Z + CUBE_HALF), yaw)
    start = u.body_pose(u.cube)[0]

    def sample():
        rod = p.getLinkState(u.robot.body, u.robot.tcp_link, physicsClientId=u.client)[4]
        pos, orn = p.getBasePositionAndOrientation(u.cube, physicsClientId=u.client)
        return rod[:2], pos[:2], planar_yaw(quat_to_matrix(orn))

    rec = PhysicsStepRecorder(monkeypatch, sample)
    for _ in range(12):  # 1.2 s at full speed: 30 cm, the cube is in the way
        env.step(np.asarray(action, dtype=np.float32))
    depth = max(_rod_depth_in_cube(*r) for r in rec.records)
    assert depth < 2e-3, f"the rod went {depth * 1000:.1f} mm into the cube"
    gaps = [np.linalg.norm(np.subtract(rod, cube)) for rod, cube, _ in rec.records]
    assert min(gaps) > CUBE_HALF + ur10_urdf.ROD_RADIUS - 2e-3  # the geometric minimum
    assert min(_rod_depth_in_cube(*r) for r in rec.records) < -0.03  # it started well clear
    moved = u.body_pose(u.cube)[0] - start
    direction = np.asarray(action) / np.linalg.norm(action)
    assert moved[:2] @ direction > 0.03, (
        f"the cube moved only {moved[:2] @ direction * 1000:.0f} mm"
    )
    if yaw == 0.0:  # a face-on push carries the cube along
        assert moved[:2] @ direction > 0.15


def test_rod_is_at_cube_height(make_task_env):
    env = make_task_env("PushingXY-v0")
    u = env.unwrapped
    env.reset(seed=0)
    tip = u.tcp_position[2]
    assert TABLE_TOP_Z < tip < TABLE_TOP_Z + 2 * CUBE_HALF  # the rod's tip is below the cube's top


# -- gripper --------------------------------------------------------------------------------------
def test_gripper_full_close_takes_about_1_3_s(make_task_env):
    env = make_task_env("PickAndPlaceXY-v0")
    u = env.unwrapped
    env.reset(seed=0)
    _park_objects(u)
    openings = []
    for _ in range(20):
        env.step(np.array([0.0, 0.0, 1.0], dtype=np.float32))
        openings.append(u.robot.finger_openings())
    openings = np.array(openings)
    closed_at = 0.1 * (1 + np.argmax(openings.max(axis=1) < 0.05))
    assert 1.1 <= closed_at <= 1.6, f"a full close took {closed_at:.1f} s"
    np.testing.assert_allclose(
        openings[:, 0], openings[:, 1], atol=0.02
    )  # the fingers move together
    for _ in range(20):
        obs, *_ = env.step(np.array([0.0, 0.0, -1.0], dtype=np.float32))
    np.testing.assert_allclose(u.robot.finger_openings(), 1.0, atol=0.02)


# -- URDF -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("tool", ["rod", "gripper"])
def test_committed_urdf_matches_the_generator(tool):
    committed = ur10_urdf.urdf_path(tool).read_text()
    assert committed == ur10_urdf.build_urdf(tool), (
        f"lerobot_fire/assets/ur10_{tool}.urdf is stale: run python -m lerobot_fire.envs.ur10_urdf"
    )


def _dh_forward(q) -> np.ndarray:
    """The flange pose from Universal Robots' DH table for the UR10 (TASKS.md)."""
    d = (0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922)
    a = (0.0, -0.612, -0.5723, 0.0, 0.0, 0.0)
    alpha = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
    t = np.eye(4)
    for i in range(6):
        ct, st, ca, sa = math.cos(q[i]), math.sin(q[i]), math.cos(alpha[i]), math.sin(alpha[i])
        t = t @ np.array(
            [
                [ct, -st * ca, st * sa, a[i] * ct],
                [st, ct * ca, -ct * sa, a[i] * st],
                [0.0, sa, ca, d[i]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return t


@pytest.fixture
def bullet_client():
    client = p.connect(p.DIRECT)
    yield client
    p.disconnect(client)


@pytest.mark.parametrize("tool", ["rod", "gripper"])
def test_urdf_kinematics_and_masses_match_the_ur10(tool, bullet_client):
    c = bullet_client
    body = p.loadURDF(str(ur10_urdf.urdf_path(tool)), useFixedBase=True, physicsClientId=c)
    joints = {
        p.getJointInfo(body, j, physicsClientId=c)[1].decode(): j
        for j in range(p.getNumJoints(body, physicsClientId=c))
    }
    links = {p.getJointInfo(body, j, physicsClientId=c)[12].decode(): j for j in joints.values()}
    arm = [joints[name] for name in ur10_urdf.JOINT_NAMES]
    masses = [p.getDynamicsInfo(body, links[f"link{i}"], physicsClientId=c)[0] for i in range(1, 7)]
    np.testing.assert_allclose(masses, (7.1, 12.7, 4.27, 2.0, 2.0, 0.365))
    infos = [p.getJointInfo(body, j, physicsClientId=c) for j in arm]
    assert all(info[2] == p.JOINT_REVOLUTE for info in infos)
    np.testing.assert_allclose(
        [info[11] for info in infos], np.radians([120, 120, 180, 180, 180, 180]), rtol=1e-5
    )
    rng = np.random.default_rng(0)
    configs = [np.zeros(6), np.array([0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0])]
    configs += list(rng.uniform(-math.pi, math.pi, size=(4, 6)))
    for q in configs:
        for j, value in zip(arm, q, strict=True):
            p.resetJointState(body, j, value, physicsClientId=c)
        state = p.getLinkState(
            body, links["tool0"], computeForwardKinematics=True, physicsClientId=c
        )
        expected = _dh_forward(q)
        np.testing.assert_allclose(state[4], expected[:3, 3], atol=1e-6)
        np.testing.assert_allclose(quat_to_matrix(state[5]), expected[:3, :3], atol=1e-6)


def test_urdf_is_made_of_primitive_shapes_only():
    for tool in ("rod", "gripper"):
        root = ET.fromstring(ur10_urdf.build_urdf(tool))
        geometries = [g for g in root.iter("geometry")]
        assert geometries
        assert all(child.tag in ("box", "cylinder", "sphere") for g in geometries for child in g)


# -- control loop ---------------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
def test_control_step_is_ten_physics_steps_with_a_fresh_jacobian_each(
    task, make_task_env, monkeypatch
):
    env = make_task_env(task)
    u = env.unwrapped
    env.reset(seed=0)
    params = p.getPhysicsEngineParameters(physicsClientId=u.client)
    assert params["fixedTimeStep"] == pytest.approx(0.01)
    assert env.metadata["render_fps"] == 10
    calls = []
    original_jacobian, original_step = p.calculateJacobian, p.stepSimulation
    monkeypatch.setattr(
        p, "calculateJacobian", lambda *a, **k: calls.append("J") or original_jacobian(*a, **k)
    )
    monkeypatch.setattr(
        p, "stepSimulation", lambda *a, **k: calls.append("S") or original_step(*a, **k)
    )
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    action[0] = 1.0
    env.step(action)
    assert calls == ["J", "S"] * 10  # the Jacobian at the current joints before every physics step
