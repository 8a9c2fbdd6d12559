"""D_E and D_pi: growable tables of normalized (state, action) pairs that training samples from."""

from __future__ import annotations

import numpy as np
import torch


class PairBuffer:
    """Append-only; ``pop_last`` moves a pair to the other buffer (the successful last pair)."""

    def __init__(self, state_dim: int, action_dim: int, capacity: int = 4096):
        self._states = np.zeros((capacity, state_dim), dtype=np.float32)
        self._actions = np.zeros((capacity, action_dim), dtype=np.float32)
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def add(self, state: np.ndarray, action: np.ndarray) -> None:
        if self._size == len(self._states):
            self._states = np.concatenate([self._states, np.zeros_like(self._states)])
            self._actions = np.concatenate([self._actions, np.zeros_like(self._actions)])
        self._states[self._size] = state
        self._actions[self._size] = action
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

    def sample(
        self, batch_size: int, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        idx = torch.randint(0, self._size, (batch_size,), generator=generator).numpy()
        return torch.from_numpy(self._states[idx]), torch.from_numpy(self._actions[idx])

    def state_dict(self) -> dict:
        return {"states": self.states.copy(), "actions": self.actions.copy()}

    def load_state_dict(self, state: dict) -> None:
        states, actions = np.asarray(state["states"]), np.asarray(state["actions"])
        self._states = np.zeros((max(len(states) * 2, 4096), states.shape[1]), dtype=np.float32)
        self._actions = np.zeros((len(self._states), actions.shape[1]), dtype=np.float32)
        self._states[: len(states)] = states
        self._actions[: len(actions)] = actions
        self._size = len(states)
