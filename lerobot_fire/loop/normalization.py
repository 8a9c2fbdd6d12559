"""Fast per-step normalization with the same formulas and stats as LeRobot's (un)normalizer.

The loop normalizes every step, and every step of every look-ahead; going through the
processor pipeline (dicts, transitions, device moves) there costs more than the policy.
A test checks that this matches ``make_fire_pre_post_processors`` exactly.
"""

from __future__ import annotations

import numpy as np
import torch
from lerobot.configs import NormalizationMode
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE

from lerobot_fire.policies.fire.configuration_fire import FireConfig

EPS = 1e-8  # LeRobot's normalizer epsilon
ENV_KEYS = {OBS_STATE: "agent_pos", OBS_ENV_STATE: "environment_state"}  # LeRobot's features_map


class Normalization:
    def __init__(self, config: FireConfig, stats: dict[str, dict]):
        self.state_keys = config.state_input_keys
        self._state_shift, self._state_scale = [], []
        for key in self.state_keys:
            mode = config.normalization_mapping[config.input_features[key].type.value]
            shift, scale = _affine(mode, stats[key])
            self._state_shift.append(shift)
            self._state_scale.append(scale)
        self._state_shift = np.concatenate(self._state_shift)
        self._state_scale = np.concatenate(self._state_scale)
        mode = config.normalization_mapping["ACTION"]
        self._action_shift, self._action_scale = _affine(mode, stats["action"])

    def state(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """(agent_pos ++ environment_state) from an env observation, normalized."""
        raw = np.concatenate([observation[ENV_KEYS[k]] for k in self.state_keys])
        return ((raw - self._state_shift) / self._state_scale).astype(np.float32)

    def states(self, raw: np.ndarray) -> np.ndarray:
        return ((raw - self._state_shift) / self._state_scale).astype(np.float32)

    def action(self, action: np.ndarray) -> np.ndarray:
        return ((np.asarray(action) - self._action_shift) / self._action_scale).astype(np.float32)

    def unnormalize_action(self, action: np.ndarray | torch.Tensor) -> np.ndarray:
        a = (
            action.detach().cpu().numpy()
            if isinstance(action, torch.Tensor)
            else np.asarray(action)
        )
        return (a * self._action_scale + self._action_shift).astype(np.float32)


def _affine(mode: NormalizationMode, stats: dict) -> tuple[np.ndarray, np.ndarray]:
    """x_norm = (x - shift) / scale for LeRobot's modes."""
    get = lambda k: np.asarray(stats[k], dtype=np.float64)  # noqa: E731
    if mode is NormalizationMode.MEAN_STD:
        return get("mean"), get("std") + EPS
    if mode is NormalizationMode.MIN_MAX:
        low, high = get("min"), get("max")
        half = np.where(high == low, EPS, high - low) / 2.0
        return low + half, half
    if mode is NormalizationMode.IDENTITY:
        n = len(get("mean")) if "mean" in stats else len(get("min"))
        return np.zeros(n), np.ones(n)
    raise ValueError(f"normalization mode {mode} is not supported by the FIRE loop.")
