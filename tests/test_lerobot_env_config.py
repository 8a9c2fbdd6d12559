"""The LeRobot env type ``fire``: config, features, parsing, and LeRobot's vector-env factory."""

from __future__ import annotations

from dataclasses import dataclass

import draccus
import gymnasium as gym
import numpy as np
import pytest
from conftest import TASK_FACTS
from lerobot.configs import FeatureType
from lerobot.envs.configs import EnvConfig
from lerobot.envs.factory import make_env
from lerobot.envs.utils import preprocess_observation

import lerobot_policy_fire  # noqa: F401  (the plugin entry: registers env type "fire")
from lerobot_fire.envs.configs import FireEnvConfig


def test_fire_is_a_registered_env_type():
    assert EnvConfig.get_choice_class("fire") is FireEnvConfig
    assert FireEnvConfig().type == "fire"


@pytest.mark.parametrize("task", list(TASK_FACTS))
def test_features_follow_the_task(task):
    _, n_agent, n_env, n_action = TASK_FACTS[task]
    cfg = FireEnvConfig(task=task)
    assert cfg.fps == 10
    assert cfg.gym_id == f"lerobot_fire/{task}"
    assert set(cfg.features) == {"action", "agent_pos", "environment_state"}
    assert cfg.features["action"].type == FeatureType.ACTION
    assert cfg.features["action"].shape == (n_action,)
    assert cfg.features["agent_pos"].type == FeatureType.STATE
    assert cfg.features["agent_pos"].shape == (n_agent,)
    assert cfg.features["environment_state"].type == FeatureType.ENV
    assert cfg.features["environment_state"].shape == (n_env,)
    assert cfg.features_map["agent_pos"] == "observation.state"
    assert cfg.features_map["environment_state"] == "observation.environment_state"
    assert cfg.features_map["action"] == "action"
    # the config's features agree with the env it makes
    env = gym.make(cfg.gym_id, **cfg.gym_kwargs)
    try:
        for key in ("agent_pos", "environment_state"):
            assert env.observation_space[key].shape == cfg.features[key].shape
        assert env.action_space.shape == cfg.features["action"].shape
        assert env.spec.max_episode_steps == TASK_FACTS[task][0]
    finally:
        env.close()


def test_pixels_state_adds_an_image_feature():
    cfg = FireEnvConfig(task="PushingXY-v0", obs_type="pixels_state")
    assert cfg.features["pixels"].type == FeatureType.VISUAL
    assert cfg.features["pixels"].shape == (96, 96, 3)
    assert cfg.features_map["pixels"] == "observation.image"


def test_episode_length_overrides_the_horizon():
    cfg = FireEnvConfig(task="PushingXY-v0", episode_length=12)
    env = gym.make(cfg.gym_id, **cfg.gym_kwargs)
    try:
        assert env.spec.max_episode_steps == 12
    finally:
        env.close()


def test_unknown_task_lists_the_known_ones():
    with pytest.raises(ValueError) as err:
        FireEnvConfig(task="Stacking-v0")
    for name in TASK_FACTS:
        assert name in str(err.value)


@dataclass
class _Cli:
    env: EnvConfig


def test_env_task_on_the_command_line():
    cfg = draccus.parse(_Cli, args=["--env.type=fire", "--env.task=PickAndPlace6Dof-v0"]).env
    assert isinstance(cfg, FireEnvConfig) and cfg.features["action"].shape == (7,)
    with pytest.raises(Exception) as err:  # draccus wraps the config's ValueError
        draccus.parse(_Cli, args=["--env.type=fire", "--env.task=Stacking-v0"])
    cause = err.value
    while cause is not None and not isinstance(cause, ValueError):
        cause = cause.__cause__ or cause.__context__
    assert isinstance(cause, ValueError)
    for name in TASK_FACTS:
        assert name in str(cause)


def test_bad_fps_or_obs_type_raise():
    with pytest.raises(ValueError, match="fps"):
        FireEnvConfig(task="PushingXY-v0", fps=30)
    with pytest.raises(ValueError, match="obs_type"):
        FireEnvConfig(task="PushingXY-v0", obs_type="pixels")


def test_make_env_builds_an_async_vector_env():
    cfg = FireEnvConfig(task="PickAndPlaceXY-v0")
    envs = make_env(cfg, n_envs=2, use_async_envs=True)
    vec = envs["fire"][0]
    try:
        assert isinstance(vec, gym.vector.AsyncVectorEnv)
        assert vec.num_envs == 2
        obs, info = vec.reset(seed=0)
        assert obs["agent_pos"].shape == (2, 3) and obs["environment_state"].shape == (2, 4)
        assert info["is_success"].shape == (2,)
        # the two copies got different seeds, so different cylinder positions
        assert not np.array_equal(obs["environment_state"][0], obs["environment_state"][1])
        actions = np.zeros((2, 3), dtype=np.float32)
        actions[:, 0] = (1.0, -1.0)
        for _ in range(3):
            obs, reward, terminated, truncated, info = vec.step(actions)
        assert obs["agent_pos"].shape == (2, 3) and obs["environment_state"].shape == (2, 4)
        assert reward.shape == (2,) and terminated.shape == (2,) and truncated.shape == (2,)
        assert obs["agent_pos"][0, 0] > obs["agent_pos"][1, 0]  # each env got its own action
        batch = preprocess_observation(obs)
        assert set(batch) == {"observation.state", "observation.environment_state"}
        assert tuple(batch["observation.state"].shape) == (2, 3)
        assert tuple(batch["observation.environment_state"].shape) == (2, 4)
        assert str(batch["observation.state"].dtype) == "torch.float32"
        np.testing.assert_allclose(batch["observation.state"].numpy(), obs["agent_pos"], rtol=1e-6)
    finally:
        vec.close()
