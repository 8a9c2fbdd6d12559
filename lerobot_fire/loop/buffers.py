"""D_E and D_pi: growable tables of normalized (state, action) pairs that training samples from."""

from __future__ import annotations

import numpy as np
import torch


def is_validation_episode(index: int, fraction: float) -> bool:
    """Whether episode ``index`` is held out: exactly ``fraction`` of episodes, evenly spread.

    Whole episodes are held out, not single pairs: a pair's neighbours in time are nearly the
    same pair, so a pair-level split lets the validation loss miss overfitting.
    """
    return int((index + 1) * fraction) > int(index * fraction)


class PairBuffer:
    """Append-only; ``pop_last`` moves a pair to the other buffer (the successful last pair).

    Each pair carries a ``validation`` flag (its episode is held out for early stopping).
    """

    def __init__(self, state_dim: int, action_dim: int, capacity: int = 4096):
        self._states = np.zeros((capacity, state_dim), dtype=np.float32)
        self._actions = np.zeros((capacity, action_dim), dtype=np.float32)
        self._validation = np.zeros(capacity, dtype=bool)
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def add(self, state: np.ndarray, action: np.ndarray, validation: bool = False) -> None:
        if self._size == len(self._states):
            self._states = np.concatenate([self._states, np.zeros_like(self._states)])
            self._actions = np.concatenate([self._actions, np.zeros_like(self._actions)])
            self._validation = np.concatenate([self._validation, np.zeros_like(self._validation)])
        self._states[self._size] = state
        self._actions[self._size] = action
        self._validation[self._size] = validation
        self._size += 1

    def pop_last(self) -> tuple[np.ndarray, np.ndarray]:
        if self._size == 0:
            raise IndexError("pop from an empty buffer")
        self._size -= 1
        return self._states[self._size].copy(), self._actions[self._size].copy()

    @property
    def states(self) -> np.ndarray:
        return self._states[: self._size]

    @property
    def actions(self) -> np.ndarray:
        return self._actions[: self._size]

    @property
    def validation(self) -> np.ndarray:
        return self._validation[: self._size]

    def split(self) -> tuple[np.ndarray, np.ndarray]:
        """Indices of the training and of the held-out (validation) pairs."""
        flags = self.validation
        return np.flatnonzero(~flags), np.flatnonzero(flags)

    def sample(
        self, batch_size: int, generator: torch.Generator, indices: np.ndarray | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A minibatch with replacement, from all pairs or from ``indices``."""
        if indices is None:
            idx = torch.randint(0, self._size, (batch_size,), generator=generator).numpy()
        else:
            idx = indices[
                torch.randint(0, len(indices), (batch_size,), generator=generator).numpy()
            ]
        return torch.from_numpy(self._states[idx]), torch.from_numpy(self._actions[idx])

    def subset(self, n: int) -> PairBuffer:
        """A copy of the first ``n`` pairs (D_E as it was when it had ``n`` pairs)."""
        out = PairBuffer(self._states.shape[1], self._actions.shape[1], capacity=max(1, n))
        out.load_state_dict(
            {
                "states": self.states[:n],
                "actions": self.actions[:n],
                "validation": self.validation[:n],
            }
        )
        return out

    def state_dict(self) -> dict:
        return {
            "states": self.states.copy(),
            "actions": self.actions.copy(),
            "validation": self.validation.copy(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Also loads states saved before pairs had a validation flag (all training pairs)."""
        states, actions = np.asarray(state["states"]), np.asarray(state["actions"])
        validation = np.asarray(state.get("validation", np.zeros(len(states), dtype=bool)))
        self._states = np.zeros((max(len(states) * 2, 4096), states.shape[1]), dtype=np.float32)
        self._actions = np.zeros((len(self._states), actions.shape[1]), dtype=np.float32)
        self._validation = np.zeros(len(self._states), dtype=bool)
        self._states[: len(states)] = states
        self._actions[: len(actions)] = actions
        self._validation[: len(validation)] = validation
        self._size = len(states)


class EpisodeBuffer:
    """D_E as episodes, for a wrapped LeRobot policy that trains on action chunks (ACT).

    Control changes hands inside an env episode, and a chunk must not run from the human's
    steps into the policy's: each run of consecutive expert frames is stored as an episode of
    its own. ``batch`` pads at episode ends as ``LeRobotDataset`` does at episode bounds (the
    index is clamped into the episode and ``{key}_is_pad`` marks the clamped entries), so a
    policy's ``forward`` sees the keys and shapes that ``lerobot-train`` gives it.
    Observations are kept raw (env keys, float32; images uint8 HWC) and converted with
    LeRobot's ``preprocess_observation``; the policy's own preprocessor normalizes them.
    """

    def __init__(self, observation_keys: list[str], action_dim: int, capacity: int = 4096):
        self.observation_keys = list(observation_keys)
        self.action_dim = action_dim
        self._capacity = capacity
        self._obs: dict[str, np.ndarray] | None = None
        self._actions = np.zeros((capacity, action_dim), dtype=np.float32)
        self._starts: list[int] = []  # first frame of each episode
        self._size = 0

    def __len__(self) -> int:
        return self._size

    @property
    def num_episodes(self) -> int:
        return len(self._starts)

    def _grow(self, needed: int, observations: dict[str, np.ndarray]) -> None:
        if self._obs is None:
            self._obs = {
                k: np.zeros((self._capacity, *np.shape(observations[k])[1:]), dtype=_dtype(k))
                for k in self.observation_keys
            }
        while self._size + needed > len(self._actions):
            self._actions = np.concatenate([self._actions, np.zeros_like(self._actions)])
            for k in self.observation_keys:
                self._obs[k] = np.concatenate([self._obs[k], np.zeros_like(self._obs[k])])

    def add_episode(self, observations: dict[str, np.ndarray], actions: np.ndarray) -> None:
        """One episode: ``observations[key]`` of shape (T, ...) per env key, ``actions`` (T, A)."""
        actions = np.asarray(actions, dtype=np.float32)
        n = len(actions)
        if n == 0:
            return
        missing = [k for k in self.observation_keys if k not in observations]
        if missing:
            raise KeyError(
                f"the episode has no {missing} observations; the wrapped policy needs "
                f"{self.observation_keys} (is the env made with the obs_type the policy needs?)."
            )
        self._grow(n, observations)
        end = self._size + n
        for k in self.observation_keys:
            self._obs[k][self._size : end] = np.asarray(observations[k])
        self._actions[self._size : end] = actions
        self._starts.append(self._size)
        self._size = end

    def add_expert_runs(self, frames) -> int:
        """Each run of consecutive expert frames of an env episode becomes an episode; returns how many."""
        runs, current = [], []
        for f in frames:
            if f.expert:
                current.append(f)
            elif current:
                runs.append(current)
                current = []
        if current:
            runs.append(current)
        for run in runs:
            obs = {k: np.stack([f.observation[k] for f in run]) for k in self.observation_keys}
            self.add_episode(obs, np.stack([f.action for f in run]))
        return len(runs)

    def episode_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        starts = np.asarray(self._starts, dtype=np.int64)
        return starts, np.append(starts[1:], self._size).astype(np.int64)

    def split(self, fraction: float) -> tuple[np.ndarray, np.ndarray]:
        """(train, validation) frame indices: every ``is_validation_episode`` episode held out.

        Whole episodes, since chunks of one episode overlap, and always the same ones, so that
        the guarded per-episode updates and the re-clones validate on the same episodes.
        With no episode held out (fewer than 1 / fraction), it validates on what it trains on.
        """
        starts, ends = self.episode_bounds()
        held = [is_validation_episode(e, fraction) for e in range(len(starts))]
        pick = lambda keep: np.concatenate(  # noqa: E731
            [np.arange(starts[e], ends[e]) for e in range(len(starts)) if held[e] == keep]
            or [np.zeros(0, np.int64)]
        )
        train, validation = pick(False), pick(True)
        if len(validation) == 0:
            validation = train
        return train, validation

    def batch(
        self,
        indices: np.ndarray,
        observation_deltas: list[int] | None = None,
        action_deltas: list[int] | None = None,
    ) -> dict[str, torch.Tensor]:
        """Frames ``indices`` as a LeRobot training batch (keys as ``LeRobotDataset`` items)."""
        from lerobot.envs.utils import preprocess_observation
        from lerobot.utils.constants import ACTION

        indices = np.asarray(indices, dtype=np.int64)
        starts, ends = self.episode_bounds()
        episode = np.searchsorted(starts, indices, side="right") - 1
        lo, hi = starts[episode], ends[episode]
        out: dict[str, torch.Tensor] = {}

        def query(deltas: list[int] | None) -> tuple[np.ndarray, np.ndarray | None]:
            if deltas is None:
                return indices, None
            raw = indices[:, None] + np.asarray(deltas, dtype=np.int64)[None, :]
            clamped = np.clip(raw, lo[:, None], hi[:, None] - 1)
            return clamped, (raw < lo[:, None]) | (raw >= hi[:, None])

        obs_idx, obs_pad = query(observation_deltas)
        flat = obs_idx.reshape(-1)
        lerobot_obs = preprocess_observation({k: self._obs[k][flat] for k in self.observation_keys})
        for key, value in lerobot_obs.items():
            out[key] = value.reshape(*obs_idx.shape, *value.shape[1:])
            if obs_pad is not None:
                out[f"{key}_is_pad"] = torch.from_numpy(obs_pad)
        act_idx, act_pad = query(action_deltas)
        out[ACTION] = torch.from_numpy(self._actions[act_idx])
        if act_pad is not None:
            out[f"{ACTION}_is_pad"] = torch.from_numpy(act_pad)
        return out

    def state_dict(self) -> dict:
        obs = {k: v[: self._size].copy() for k, v in (self._obs or {}).items()}
        return {
            "observations": obs,
            "actions": self._actions[: self._size].copy(),
            "starts": list(self._starts),
        }

    def load_state_dict(self, state: dict) -> None:
        self._obs, self._size, self._starts = None, 0, []
        self._actions = np.zeros((self._capacity, self.action_dim), dtype=np.float32)
        starts = list(state["starts"]) + [len(state["actions"])]
        for a, b in zip(starts[:-1], starts[1:], strict=True):
            self.add_episode(
                {k: v[a:b] for k, v in state["observations"].items()}, state["actions"][a:b]
            )


def _dtype(env_key: str):
    return np.uint8 if env_key == "pixels" else np.float32
