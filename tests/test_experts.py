"""Scripted experts: seeded success, recovery from perturbed states, the unsolvable check, config.

Thresholds follow the 100-episode numbers in docs/EXPERTS.md (``scripts/measure_experts.py``):
noise-free 100 % on every task, noisy (the default ``ExpertConfig()``) 97-100 %, from
perturbed states 99-100 %. Ten episodes per task may therefore miss at most one noise-free
and two noisy episodes; a miss beyond that is a regression, not bad luck.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pybullet as p
import pytest

from lerobot_fire.data.demonstrations import run_expert_episode
from lerobot_fire.envs import TASK_NAMES, make
from lerobot_fire.envs.base_env import TABLE_TOP_Z
from lerobot_fire.experts import EXPERTS, ExpertConfig, make_expert
from lerobot_fire.experts.perturbations import PERTURBATIONS, finish, perturb, task_object

TASKS = list(TASK_NAMES)
CLEAN = ExpertConfig(noise=0.0)


@pytest.fixture(scope="module")
def envs():
    made = {task: make(task) for task in TASKS}
    yield made
    for env in made.values():
        env.close()


def test_every_task_has_an_expert(envs):
    assert set(EXPERTS) == set(TASKS)
    for task, env in envs.items():
        assert type(make_expert(env)) is EXPERTS[task]


# -- from the start ----------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
def test_noise_free_and_noisy_experts_succeed_and_noise_costs_time(envs, task):
    env = envs[task]
    results = {}
    for name, config in (("clean", CLEAN), ("noisy", ExpertConfig())):
        expert = make_expert(env, config, seed=0)
        results[name] = [run_expert_episode(env, expert, seed) for seed in range(10)]
    clean_ok = sum(ok for ok, _ in results["clean"])
    noisy_ok = sum(ok for ok, _ in results["noisy"])
    assert clean_ok >= 9, results["clean"]
    assert noisy_ok >= 8, results["noisy"]
    # Human-like demonstrations are suboptimal: slower than the clean controller.
    clean_steps = np.mean([steps for ok, steps in results["clean"] if ok])
    noisy_steps = np.mean([steps for ok, steps in results["noisy"] if ok])
    assert noisy_steps > clean_steps * 1.1


@pytest.mark.parametrize("task", TASKS)
def test_noisy_expert_is_deterministic_under_its_seed(envs, task):
    env = envs[task]

    def actions(seed):
        expert = make_expert(env, ExpertConfig(), seed)
        obs, _ = env.reset(seed=3)
        expert.reset(seed=seed)
        out = []
        for _ in range(15):
            action = expert.act(obs)
            out.append(action)
            obs, *_ = env.step(action)
        return np.array(out)

    first, again, other = actions(7), actions(7), actions(8)
    np.testing.assert_array_equal(first, again)
    assert not np.allclose(first, other)
    assert first.dtype == np.float32 and np.all(np.abs(first) <= 1.0)


# -- taking over mid-episode --------------------------------------------------------------------
def _perturbed(env, task, seed, mode, k):
    env.reset(seed=seed)
    perturb(env, mode, k, np.random.default_rng([seed, 99]), seed + 1000)


@pytest.mark.parametrize("task", TASKS)
def test_noise_free_expert_finishes_from_perturbed_states(envs, task):
    """Three states per perturbation (random, expert-then-random, lure, shove), k = 15, 27, 40."""
    env = envs[task]
    raw = env.unwrapped
    horizon = raw.task.horizon
    outcomes = []
    for i in range(3 * len(PERTURBATIONS)):
        mode = PERTURBATIONS[i % len(PERTURBATIONS)]
        k = (15, 27, 40)[i // len(PERTURBATIONS)]
        _perturbed(env, task, 100 + i, mode, k)
        expert = make_expert(env, CLEAN, seed=i)
        if expert.unsolvable_reason() is not None:
            continue
        ok, steps = finish(env, expert, horizon)
        outcomes.append((mode, k, ok, steps))
    assert len(outcomes) >= 9, outcomes
    assert sum(ok for _, _, ok, _ in outcomes) >= len(outcomes) - 1, outcomes


@pytest.mark.parametrize("task", TASKS)
def test_clean_expert_keeps_no_memory(envs, task):
    """What the expert does depends on the scene only: a fresh one takes over seamlessly."""
    env = envs[task]
    _perturbed(env, task, seed=5, mode="expert_then_random", k=20)
    old = make_expert(env, CLEAN, seed=0)
    for _ in range(5):
        env.unwrapped.step(old.act())
    fresh = make_expert(env, CLEAN, seed=1)
    np.testing.assert_allclose(fresh.clean_action(), old.clean_action())
    np.testing.assert_allclose(fresh.act(), fresh.clean_action().astype(np.float32), atol=1e-7)


def test_pushing_expert_goes_round_to_push_a_cube_past_the_goal(envs):
    env = envs["PushingXY-v0"]
    raw = env.unwrapped
    env.reset(seed=0)
    # The cube beyond the goal cube, the rod on the far side of both.
    raw.set_body_pose(raw.cube, (0.84, 0.15, TABLE_TOP_Z + 0.03), 0.4)
    ok, _ = finish(env, make_expert(env, CLEAN), raw.task.horizon)
    assert ok


def test_pick_and_place_xy_expert_recovers_from_fingers_shut_next_to_the_cylinder(envs):
    env = envs["PickAndPlaceXY-v0"]
    raw = env.unwrapped
    env.reset(seed=1)
    cylinder = raw.body_pose(raw.cylinder)[0]
    # Drive the hand to just beside the cylinder in x (not round it) with the fingers shut.
    for _ in range(25):
        offset = cylinder[:2] + np.array([0.075, 0.0]) - raw.tcp_position[:2]
        raw.step(np.array([*np.clip(offset * 30, -1, 1), 1.0]))
    assert raw.robot.finger_openings().max() < 0.2
    ok, _ = finish(env, make_expert(env, CLEAN), raw.task.horizon)
    assert ok


def test_six_dof_expert_straightens_a_tilted_tool(envs):
    env = envs["PickAndPlace6Dof-v0"]
    raw = env.unwrapped
    env.reset(seed=2)
    for _ in range(10):  # about 1 rad about x and 0.5 rad about z, fingers shut
        raw.step(np.array([0, 0, -0.3, 1.0, 0, 0.5, 1.0]))
    tool_z = raw.robot.tcp_pose()[1]
    tilt = math.degrees(math.acos(-(1.0 - 2.0 * (tool_z[0] ** 2 + tool_z[1] ** 2))))
    assert tilt > 30
    ok, _ = finish(env, make_expert(env, CLEAN), raw.task.horizon)
    assert ok


def test_six_dof_expert_knocks_over_a_block_standing_on_its_end(envs):
    env = envs["PickAndPlace6Dof-v0"]
    raw = env.unwrapped
    env.reset(seed=0)
    upright = p.getQuaternionFromEuler([0.0, math.pi / 2, 0.7])
    p.resetBasePositionAndOrientation(
        raw.block, (0.75, -0.25, TABLE_TOP_Z + 0.075), upright, physicsClientId=raw.client
    )
    for _ in range(3):
        raw.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
    expert = make_expert(env, CLEAN)
    assert expert.unsolvable_reason() is None
    ok, _ = finish(env, expert, raw.task.horizon)
    assert ok


# -- what cannot be finished -------------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
def test_unsolvable_reason_flags_an_object_off_the_table_or_out_of_reach(envs, task):
    env = envs[task]
    raw = env.unwrapped
    env.reset(seed=0)
    expert = make_expert(env, CLEAN)
    assert expert.unsolvable_reason() is None
    body = task_object(raw)
    p.resetBasePositionAndOrientation(
        body, (0.8, -0.15, 0.3), (0, 0, 0, 1), physicsClientId=raw.client
    )
    assert "off the table" in expert.unsolvable_reason()
    # On the table, but well beyond the tool's reach in x.
    far = raw.task.position_high[0] + 0.12
    p.resetBasePositionAndOrientation(
        body, (far, -0.15, TABLE_TOP_Z + 0.04), (0, 0, 0, 1), physicsClientId=raw.client
    )
    assert "reach" in expert.unsolvable_reason()


def test_perturb_rejects_an_unknown_mode(envs):
    env = envs["PushingXY-v0"]
    env.reset(seed=0)
    with pytest.raises(ValueError, match="unknown perturbation 'kick'"):
        perturb(env, "kick", 5, np.random.default_rng(0))


# -- cost and configuration ---------------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
def test_expert_costs_little_next_to_a_step(envs, task):
    env = envs[task]
    raw = env.unwrapped
    expert = make_expert(env, CLEAN)
    env.reset(seed=0)
    act_s = step_s = 0.0
    for _ in range(30):
        start = time.perf_counter()
        action = expert.act()
        act_s += time.perf_counter() - start
        start = time.perf_counter()
        raw.step(action)
        step_s += time.perf_counter() - start
    assert act_s < 0.5 * step_s, (act_s, step_s)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"noise": -0.1}, "noise must be finite and >= 0"),
        ({"noise": float("nan")}, "noise must be finite and >= 0"),
        ({"action_noise_std": -1.0}, "action_noise_std"),
        ({"action_noise_correlation": 1.0}, "action_noise_correlation"),
        ({"action_noise_correlation": -0.2}, "action_noise_correlation"),
        ({"pace_range": (0.0, 1.0)}, "pace_range"),
        ({"pace_range": (0.9, 0.5)}, "pace_range"),
        ({"pace_range": (0.5, 1.2)}, "pace_range"),
        ({"hesitation_prob": 1.5}, "hesitation_prob"),
        ({"hesitation_steps": (0, 3)}, "hesitation_steps"),
        ({"hesitation_steps": (4, 2)}, "hesitation_steps"),
        ({"hesitation_steps": (1, 2, 3)}, "hesitation_steps"),
    ],
)
def test_expert_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ExpertConfig(**kwargs)


def test_noise_free_config_ignores_the_other_settings(envs):
    env = envs["PickAndPlace6Dof-v0"]
    env.reset(seed=4)
    config = ExpertConfig(
        noise=0.0, action_noise_std=1.0, hesitation_prob=1.0, pace_range=(0.1, 0.2)
    )
    expert = make_expert(env, config, seed=0)
    np.testing.assert_allclose(
        expert.act(), np.clip(expert.clean_action(), -1, 1).astype(np.float32)
    )
