"""The Gymnasium API of the three tasks: ids, spaces, observations, success, seeding, bad input."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import TASK_FACTS
from gymnasium.utils.env_checker import check_env

from lerobot_fire.envs import TASK_NAMES, make, task_spec
from lerobot_fire.envs.base_env import SUCCESS_HOLD_STEPS, TABLE_TOP_Z

TASKS = list(TASK_FACTS)


def test_task_names_are_the_three_tasks():
    assert set(TASK_NAMES) == set(TASK_FACTS)


def test_ids_are_registered_on_import_with_the_horizons():
    code = (
        "import gymnasium as gym, lerobot_fire\n"
        "for t in ('PushingXY-v0', 'PickAndPlaceXY-v0', 'PickAndPlace6Dof-v0'):\n"
        "    print(t, gym.spec('lerobot_fire/' + t).max_episode_steps)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert "PushingXY-v0 70" in out
    assert "PickAndPlaceXY-v0 70" in out
    assert "PickAndPlace6Dof-v0 80" in out


@pytest.mark.parametrize("task", TASKS)
def test_gym_make_gives_time_limit_of_horizon(task):
    horizon = TASK_FACTS[task][0]
    env = gym.make(f"lerobot_fire/{task}")
    try:
        assert env.spec.max_episode_steps == horizon
        assert env.unwrapped.task.horizon == horizon
        env.reset(seed=0)
        zero = np.zeros(env.action_space.shape, dtype=np.float32)
        for t in range(1, horizon + 1):
            _, _, terminated, truncated, _ = env.step(zero)
            assert not terminated
            assert truncated == (t == horizon), f"truncated={truncated} at step {t} of {horizon}"
    finally:
        env.close()


@pytest.mark.parametrize("task", TASKS)
def test_spaces_and_observation_layout(task, make_task_env, random_actions):
    _, n_agent, n_env, n_action = TASK_FACTS[task]
    env = make_task_env(task)
    assert env.action_space.shape == (n_action,)
    assert np.all(env.action_space.low == -1.0) and np.all(env.action_space.high == 1.0)
    assert set(env.observation_space.spaces) == {"agent_pos", "environment_state"}
    assert env.observation_space["agent_pos"].shape == (n_agent,)
    assert env.observation_space["environment_state"].shape == (n_env,)

    obs, info = env.reset(seed=3)
    assert set(obs) == {"agent_pos", "environment_state"}
    assert obs["agent_pos"].shape == (n_agent,) and obs["environment_state"].shape == (n_env,)
    assert obs in env.observation_space
    assert info["is_success"] is False
    for action in random_actions(n_action, 8, seed=1):
        obs, reward, terminated, truncated, info = env.step(action)
        assert obs in env.observation_space
        assert np.all(np.isfinite(obs["agent_pos"])) and np.all(
            np.isfinite(obs["environment_state"])
        )
        assert isinstance(info["is_success"], bool)
        assert isinstance(reward, float)


def _angle_features_unit(cos_sin):
    assert math.isclose(cos_sin[0] ** 2 + cos_sin[1] ** 2, 1.0, abs_tol=1e-9)


def test_pushing_observation_contents(make_task_env):
    env = make_task_env("PushingXY-v0")
    u = env.unwrapped
    cubes = []
    for seed in range(8):
        obs, _ = env.reset(seed=seed)
        a, s = obs["agent_pos"], obs["environment_state"]
        np.testing.assert_allclose(a, u.tcp_position[:2], atol=1e-12)
        np.testing.assert_allclose(s[2:4], (0.75, 0.05), atol=1e-4)  # goal cube (dynamic, settled)
        cube = u.body_pose(u.cube)[0]
        np.testing.assert_allclose(s[0:2], cube[:2], atol=1e-12)
        assert 0.625 <= s[0] <= 0.875 and -0.20 <= s[1] <= -0.10
        _angle_features_unit(s[4:6])
        cubes.append(s[[0, 1, 4]])
    cubes = np.array(cubes)
    assert np.ptp(cubes[:, 0]) > 0.05 and np.ptp(cubes[:, 1]) > 0.02 and np.ptp(cubes[:, 2]) > 0.5


def test_pick_and_place_xy_observation_contents(make_task_env):
    env = make_task_env("PickAndPlaceXY-v0")
    u = env.unwrapped
    cylinders = []
    for seed in range(8):
        obs, _ = env.reset(seed=seed)
        a, s = obs["agent_pos"], obs["environment_state"]
        np.testing.assert_allclose(a[:2], u.tcp_position[:2], atol=1e-12)
        assert a[2] == -1.0  # not grasping
        np.testing.assert_allclose(s[0:2], (0.80, -0.15), atol=1e-12)  # coaster
        np.testing.assert_allclose(s[2:4], u.body_pose(u.cylinder)[0][:2], atol=1e-12)
        assert 0.675 <= s[2] <= 0.925 and -0.05 <= s[3] <= 0.05
        cylinders.append(s[2:4])
    assert np.ptp(np.array(cylinders), axis=0).min() > 0.02


def test_pick_and_place_6dof_observation_contents(make_task_env):
    env = make_task_env("PickAndPlace6Dof-v0")
    u = env.unwrapped
    blocks = []
    for seed in range(8):
        obs, _ = env.reset(seed=seed)
        a, s = obs["agent_pos"], obs["environment_state"]
        np.testing.assert_allclose(a[:3], u.tcp_position, atol=1e-12)
        assert math.isclose(np.linalg.norm(a[3:7]), 1.0, abs_tol=1e-9) and a[6] >= 0.0
        np.testing.assert_allclose(a[7:9], 1.0, atol=0.01)  # fingers open at the start
        np.testing.assert_allclose(s[0:2], (0.75, 0.0), atol=1e-12)  # plate
        np.testing.assert_allclose(s[3:6], u.body_pose(u.block)[0], atol=1e-12)
        assert math.isclose(s[5], TABLE_TOP_Z + 0.03, abs_tol=1e-3)  # resting on the table
        _angle_features_unit(s[6:8])
        blocks.append(s[[3, 4, 6, 7]])
    blocks = np.array(blocks)
    assert np.ptp(blocks[:, 0]) <= 0.05 and np.ptp(blocks[:, 1]) <= 0.05  # a 5 cm square
    assert np.ptp(blocks[:, 0]) > 0.01 and np.ptp(blocks[:, 1]) > 0.01
    assert np.ptp(blocks[:, 2]) > 0.5  # yaw varies


def test_6dof_quaternion_keeps_w_non_negative_while_turning(make_task_env):
    env = make_task_env("PickAndPlace6Dof-v0")
    env.reset(seed=0)
    turn = np.array([0, 0, 0, 0, 0, 1.0, -1.0], dtype=np.float32)
    quats = []
    for _ in range(40):  # 4 rad about the vertical, through the w = 0 flip of a raw quaternion
        obs, *_ = env.step(turn)
        quats.append(obs["agent_pos"][3:7])
    quats = np.array(quats)
    assert np.all(quats[:, 3] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-9)
    angles = 2 * np.arccos(np.clip(quats[:, 3], -1, 1))
    assert angles.max() > 2.5  # it did turn far


@pytest.mark.parametrize("task", TASKS)
def test_pixels_state_adds_an_image(task, make_task_env):
    env = make_task_env(task, obs_type="pixels_state")
    assert env.observation_space["pixels"].shape == (96, 96, 3)
    assert env.observation_space["pixels"].dtype == np.uint8
    obs, _ = env.reset(seed=0)
    first = obs["pixels"]
    assert first.dtype == np.uint8 and first.shape == (96, 96, 3)
    assert obs in env.observation_space
    assert first.std() > 10  # a scene, not a blank frame
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    action[0] = 1.0
    for _ in range(5):
        obs, *_ = env.step(action)
    assert obs["pixels"].shape == (96, 96, 3) and obs in env.observation_space
    assert np.abs(obs["pixels"].astype(int) - first.astype(int)).sum() > 0  # the arm moved


def test_render_returns_rgb_uint8(make_task_env):
    env = make_task_env("PickAndPlaceXY-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] >= 64 and frame.shape[1] >= 64
    assert frame.std() > 10


@pytest.mark.parametrize("task", TASKS)
def test_gymnasium_env_checker_passes(task, make_task_env):
    env = make_task_env(task)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)


# -- success rule -------------------------------------------------------------------------------
def _put_object_on_goal(u) -> None:
    name = u.task.name
    if name == "PushingXY-v0":
        u.set_body_pose(u.cube, (0.75, -0.02, TABLE_TOP_Z + 0.03))  # 7 cm from the goal cube
    elif name == "PickAndPlaceXY-v0":
        u.set_body_pose(u.cylinder, (0.80, -0.15, TABLE_TOP_Z + 0.035))
    else:
        u.set_body_pose(u.block, (0.75, 0.0, TABLE_TOP_Z + 0.004 + 0.03))


def _move_object_away(u) -> None:
    name = u.task.name
    if name == "PushingXY-v0":
        u.set_body_pose(u.cube, (0.75, -0.15, TABLE_TOP_Z + 0.03))
    elif name == "PickAndPlaceXY-v0":
        u.set_body_pose(u.cylinder, (0.90, 0.0, TABLE_TOP_Z + 0.035))
    else:
        u.set_body_pose(u.block, (0.75, -0.25, TABLE_TOP_Z + 0.03))


@pytest.mark.parametrize("task", TASKS)
def test_success_needs_five_consecutive_steps_within_radius(task, make_task_env):
    env = make_task_env(task)
    u = env.unwrapped
    env.reset(seed=0)
    _put_object_on_goal(u)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    successes, rewards = [], []
    for _ in range(SUCCESS_HOLD_STEPS + 2):
        _, reward, terminated, _, info = env.step(zero)
        assert info["distance"] < u.task.success_radius
        assert not terminated  # the episode runs on unless terminate_on_success
        successes.append(info["is_success"])
        rewards.append(reward)
    assert SUCCESS_HOLD_STEPS == 5
    assert successes == [False] * 4 + [True] * 3
    assert rewards == [0.0] * 4 + [1.0] * 3
    _move_object_away(u)
    _, reward, _, _, info = env.step(zero)
    assert info["distance"] > u.task.success_radius
    assert info["is_success"] is False and reward == 0.0


def test_terminate_on_success_ends_the_episode(make_task_env):
    env = make_task_env("PickAndPlaceXY-v0", terminate_on_success=True)
    env.reset(seed=0)
    _put_object_on_goal(env.unwrapped)
    zero = np.zeros(3, dtype=np.float32)
    flags = [env.step(zero)[2] for _ in range(SUCCESS_HOLD_STEPS)]
    assert flags == [False] * 4 + [True]


# -- determinism --------------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_actions_same_trajectory(
    task, make_task_env, random_actions, rollout, same_trajectory
):
    n_action = TASK_FACTS[task][3]
    actions = random_actions(n_action, 25, seed=7)
    env = make_task_env(task)
    first = rollout(env, actions, seed=11)
    other = rollout(env, random_actions(n_action, 10, seed=8), seed=12)  # a reset in between
    again = rollout(env, actions, seed=11)
    same_trajectory(first, again)
    fresh = rollout(make_task_env(task), actions, seed=11)  # a separately constructed env
    same_trajectory(first, fresh)
    # and the comparison can fail: another seed gives another trajectory
    assert not np.array_equal(first["obs.environment_state"][:10], other["obs.environment_state"])


@pytest.mark.parametrize("task", TASKS)
def test_snapshot_restore_gives_the_same_future(
    task, make_task_env, random_actions, rollout, same_trajectory
):
    n_action = TASK_FACTS[task][3]
    env = make_task_env(task)
    u = env.unwrapped
    rollout(env, random_actions(n_action, 12, seed=1), seed=5)
    future = random_actions(n_action, 15, seed=2)
    snap = u.snapshot()
    step_count = u.step_count
    first = rollout(env, future, reset=False)
    u.restore(snap)
    assert u.step_count == step_count
    second = rollout(env, future, reset=False)
    same_trajectory(first, second)
    # the env's random generator is part of the snapshot: the next unseeded reset matches too
    u.restore(snap)
    obs_a, _ = env.reset()
    u.restore(snap)
    obs_b, _ = env.reset()
    assert np.array_equal(obs_a["environment_state"], obs_b["environment_state"])
    u.release(snap)
    obs, *_ = env.step(future[0])  # the env is still fine after release
    assert obs in env.observation_space


def test_restore_undoes_a_different_branch(make_task_env, random_actions, rollout, same_trajectory):
    env = make_task_env("PickAndPlace6Dof-v0")
    u = env.unwrapped
    rollout(env, random_actions(7, 5, seed=3), seed=9)
    snap = u.snapshot()
    future = random_actions(7, 10, seed=4)
    first = rollout(env, future, reset=False)
    u.restore(snap)
    rollout(env, -future, reset=False)  # go somewhere else, gripper state included
    u.restore(snap)
    same_trajectory(first, rollout(env, future, reset=False))
    u.release(snap)


# -- bad input ----------------------------------------------------------------------------------
def test_unknown_task_lists_the_known_ones():
    for call in (lambda: make("Pushing-v9"), lambda: task_spec("Pushing-v9")):
        with pytest.raises(ValueError) as err:
            call()
        for name in TASK_FACTS:
            assert name in str(err.value)
    assert task_spec("lerobot_fire/PushingXY-v0").name == "PushingXY-v0"


def test_bad_constructor_arguments_raise():
    with pytest.raises(ValueError, match="obs_type"):
        make("PushingXY-v0", obs_type="rgb")
    with pytest.raises(ValueError, match="render_mode"):
        make("PushingXY-v0", render_mode="video")


@pytest.mark.parametrize("task", TASKS)
def test_wrong_action_shape_or_non_finite_raises(task, make_task_env):
    n_action = TASK_FACTS[task][3]
    env = make_task_env(task)
    env.reset(seed=0)
    u = env.unwrapped
    for bad in (np.zeros(n_action + 1), np.zeros(n_action - 1), np.zeros((1, n_action)), 0.0):
        with pytest.raises(ValueError, match=rf"\({n_action},\)"):
            env.step(bad)
    for value in (np.nan, np.inf, -np.inf):
        action = np.zeros(n_action)
        action[0] = value
        with pytest.raises(ValueError, match="finite"):
            env.step(action)
    assert u.step_count == 0  # rejected actions did not advance the env


@pytest.mark.parametrize("task", TASKS)
def test_actions_beyond_one_are_clipped(
    task, make_task_env, random_actions, rollout, same_trajectory
):
    n_action = TASK_FACTS[task][3]
    signs = np.sign(random_actions(n_action, 12, seed=5))
    env = make_task_env(task)
    big = rollout(env, 5.0 * signs, seed=2)
    unit = rollout(env, 1.0 * signs, seed=2)
    same_trajectory(big, unit)
    mixed = random_actions(n_action, 12, seed=6, scale=3.0)
    same_trajectory(rollout(env, mixed, seed=2), rollout(env, np.clip(mixed, -1, 1), seed=2))
    # and clipping is not "ignore": half speed differs from full speed
    half = rollout(env, 0.5 * signs, seed=2)
    assert not np.array_equal(half["obs.agent_pos"], unit["obs.agent_pos"])


@pytest.mark.parametrize("task", TASKS)
def test_end_effector_starts_at_the_same_pose_every_episode(task, make_task_env, random_actions):
    env = make_task_env(task)
    u = env.unwrapped
    starts = []
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        starts.append(obs["agent_pos"])
        np.testing.assert_allclose(u.tcp_position, u.task.start_position, atol=1e-5)
        for action in random_actions(env.action_space.shape[0], 10, seed=seed):
            env.step(action)  # wander off before the next reset
    for start in starts[1:]:
        assert np.array_equal(start, starts[0])
    assert u.task.start_position[2] > TABLE_TOP_Z


def test_human_render_mode_without_a_display_runs_headless(monkeypatch, make_task_env):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.warns(UserWarning, match="display"):
        env = make_task_env("PushingXY-v0", render_mode="human")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3
