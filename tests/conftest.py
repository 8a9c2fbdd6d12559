"""Shared fixtures for the environment tests: task facts from TASKS.md, env factory, rollouts."""

from __future__ import annotations

import numpy as np
import pytest

import lerobot_fire  # noqa: F401  (registers the Gymnasium ids)
from lerobot_fire.envs import make

# name -> (horizon T, len(agent_pos), len(environment_state), action dim), from TASKS.md.
TASK_FACTS = {
    "PushingXY-v0": (70, 2, 6, 2),
    "PickAndPlaceXY-v0": (70, 3, 4, 3),
    "PickAndPlace6Dof-v0": (80, 9, 8, 7),
}


@pytest.fixture
def make_task_env():
    """``lerobot_fire.envs.make`` that closes every env it made when the test ends."""
    envs = []

    def _make(task: str, **kwargs):
        env = make(task, **kwargs)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()


def _random_actions(action_dim: int, steps: int, seed: int, scale: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (scale * rng.uniform(-1.0, 1.0, size=(steps, action_dim))).astype(np.float32)


def _rollout(env, actions, seed: int | None = None, reset: bool = True) -> dict[str, np.ndarray]:
    """Step ``env`` through ``actions`` (after ``reset(seed=seed)`` unless ``reset`` is False).

    Returns the stacked observations (one array per key, the reset one first when reset),
    rewards, terminated/truncated flags and is_success, for exact comparisons.
    """
    obs_list, rewards, terminated, truncated, success = [], [], [], [], []
    if reset:
        obs, info = env.reset(seed=seed)
        obs_list.append(obs)
        success.append(info["is_success"])
    for action in actions:
        obs, reward, term, trunc, info = env.step(action)
        obs_list.append(obs)
        rewards.append(reward)
        terminated.append(term)
        truncated.append(trunc)
        success.append(info["is_success"])
    out = {f"obs.{key}": np.stack([o[key] for o in obs_list]) for key in obs_list[0]}
    out.update(
        reward=np.asarray(rewards),
        terminated=np.asarray(terminated),
        truncated=np.asarray(truncated),
        is_success=np.asarray(success),
    )
    return out


@pytest.fixture
def random_actions():
    """``random_actions(action_dim, steps, seed, scale=1.0)``: seeded uniform actions."""
    return _random_actions


@pytest.fixture
def rollout():
    """``rollout(env, actions, seed=None, reset=True)``: the stacked trajectory of a run."""
    return _rollout


def assert_same_trajectory(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key]), f"{key} differs between the two runs"


@pytest.fixture
def same_trajectory():
    """``same_trajectory(a, b)``: assert two rollouts are identical bit for bit."""
    return assert_same_trajectory
