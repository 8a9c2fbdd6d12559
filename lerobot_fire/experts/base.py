"""What every scripted expert shares: human-like imperfection on top of a clean controller."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from lerobot_fire.envs.base_env import TABLE_TOP_Z, FireTaskEnv

# The table top's extent in the world (see ``FireTaskEnv._build_table``).
TABLE_X = (0.35, 1.25)
TABLE_Y = (-0.70, 0.40)


@dataclass
class ExpertConfig:
    """Imperfection of a scripted expert. ``noise`` scales all of it: 0 is noise-free, 1 human-like."""

    noise: float = 1.0
    action_noise_std: float = 0.2  # Gaussian noise on the motion part of the action, at noise=1
    # Step-to-step correlation of that noise (an AR(1) process with the same spread): 0 is
    # white noise; a person's error drifts, so it does not average out over a few steps.
    action_noise_correlation: float = 0.8
    # Per episode, at noise=1, a person moves at a pace drawn from this range (1 = the
    # controller's full speed); the motion part of the clean action is scaled by it.
    pace_range: tuple[float, float] = (0.6, 1.0)
    hesitation_prob: float = 0.03  # chance per step, at noise=1, that the expert pauses
    hesitation_steps: tuple[int, int] = (2, 5)  # a pause lasts this many steps (inclusive range)

    def __post_init__(self) -> None:
        if not np.isfinite(self.noise) or self.noise < 0:
            raise ValueError(
                f"expert noise must be finite and >= 0 (0 is noise-free), got {self.noise}."
            )
        if not np.isfinite(self.action_noise_std) or self.action_noise_std < 0:
            raise ValueError(
                f"action_noise_std must be finite and >= 0, got {self.action_noise_std}."
            )
        if not 0 <= self.action_noise_correlation < 1:
            raise ValueError(
                f"action_noise_correlation must be in [0, 1), got {self.action_noise_correlation}."
            )
        if not 0 <= self.hesitation_prob <= 1:
            raise ValueError(f"hesitation_prob must be in [0, 1], got {self.hesitation_prob}.")
        if len(self.pace_range) != 2 or not 0 < self.pace_range[0] <= self.pace_range[1] <= 1:
            raise ValueError(
                f"pace_range must be (low, high) with 0 < low <= high <= 1, got {self.pace_range}."
            )
        if len(self.hesitation_steps) != 2:
            raise ValueError(f"hesitation_steps must be (low, high), got {self.hesitation_steps}.")
        low, high = self.hesitation_steps
        if not 1 <= low <= high:
            raise ValueError(
                f"hesitation_steps must be (low, high) with 1 <= low <= high, got {self.hesitation_steps}."
            )


class ScriptedExpert(abc.ABC):
    """A controller that can finish its task from any reasonable state.

    ``clean_action`` reads the simulator (as a person watching the scene would) and
    returns the noise-free action; ``act`` adds the configured imperfection. The clean
    controller keeps no memory between steps: what it does depends on the scene only,
    so it can take over from a policy (or a person) at any step.

    ``goal_override`` (an xy or xyz point, or None) makes the expert bring the object
    there instead of to the task's goal; tests use it to leave the scene in odd states.
    """

    def __init__(self, env, config: ExpertConfig | None = None, seed: int | None = None):
        self.env: FireTaskEnv = env.unwrapped
        self.config = config or ExpertConfig()
        self.task = self.env.task
        self.rng = np.random.default_rng(seed)
        self._pause_left = 0
        self._noise = np.zeros(len(self.task.motion_axes))
        self._pace = self._draw_pace()
        self.goal_override: np.ndarray | None = None

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._pause_left = 0
        self._noise[:] = 0.0
        self._pace = self._draw_pace()

    def _draw_pace(self) -> float:
        cfg = self.config
        if cfg.noise <= 0 or cfg.pace_range == (1.0, 1.0):
            return 1.0
        low, high = cfg.pace_range
        return float(max(1.0 - cfg.noise * (1.0 - self.rng.uniform(low, high)), 0.05))

    @abc.abstractmethod
    def clean_action(self) -> np.ndarray:
        """The noise-free action for the current scene."""

    def unsolvable_reason(self) -> str | None:
        """Why the task can no longer be finished from this state (None: it can).

        Physical reasons only (an object off the table or out of the tool's reach),
        never "the expert would probably fail".
        """
        return None

    def act(self, observation=None) -> np.ndarray:
        action = self.clean_action()
        cfg = self.config
        n_motion = len(self.task.motion_axes)
        if cfg.noise > 0:
            action[:n_motion] *= self._pace
            if self._pause_left == 0 and self.rng.random() < cfg.hesitation_prob * cfg.noise:
                low, high = cfg.hesitation_steps
                self._pause_left = int(self.rng.integers(low, high + 1))
            if self._pause_left > 0:
                self._pause_left -= 1
                action[:n_motion] = 0.0
            rho = cfg.action_noise_correlation
            fresh = self.rng.normal(0.0, cfg.action_noise_std * cfg.noise, n_motion)
            self._noise = rho * self._noise + np.sqrt(1.0 - rho * rho) * fresh
            action[:n_motion] += self._noise
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    # -- shared helpers ----------------------------------------------------------------------
    def velocity_towards(self, target, current, gain: float = 8.0) -> np.ndarray:
        """A P-controller in action units (1 = full speed), saturated as a whole vector."""
        v = gain * (np.asarray(target) - np.asarray(current)) / self.task.max_linear_speed
        peak = np.max(np.abs(v))
        return v / peak if peak > 1.0 else v

    def goal_point(self, default) -> np.ndarray:
        """The point the object should go to: ``goal_override`` if set, else ``default``."""
        goal = np.array(default, dtype=np.float64)
        if self.goal_override is not None:
            override = np.asarray(self.goal_override, dtype=np.float64)
            goal[: len(override)] = override[: len(goal)]
        return goal

    def off_table(self, position) -> bool:
        """True if a body's centre at ``position`` has left the table top (fallen off it)."""
        x, y, z = position
        inside = TABLE_X[0] < x < TABLE_X[1] and TABLE_Y[0] < y < TABLE_Y[1]
        return not inside or z < TABLE_TOP_Z

    def within_reach(self, xy, margin: float = 0.0) -> bool:
        """True if the tool's xy position limits, grown by ``margin``, contain ``xy``."""
        low, high = self.task.position_low, self.task.position_high
        return all(low[i] - margin <= xy[i] <= high[i] + margin for i in range(2))
