"""The one interface the FIRE loop talks to, whoever the human is (simulated, keyboard, gamepad)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass
class PolicyContext:
    """What the human may look at when asked: the env, where it stands, and the policy itself.

    ``policy_action(obs)`` gives the policy's action for an observation without side effects,
    so a simulated human can imagine the policy carrying on (look-ahead).
    """

    env: object
    observation: dict[str, np.ndarray]
    step: int
    horizon: int
    policy_action: Callable[[dict[str, np.ndarray]], np.ndarray]
    correction_steps: int = 0


@dataclass
class HumanStats:
    """The human's cost over a session (FIRE.md: every run reports it)."""

    queries_answered: int = 0
    takeovers_unprompted: int = 0
    correction_steps: int = 0
    lookahead_steps: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@runtime_checkable
class Human(Protocol):
    """A human in FIRE's loop: drives when in control, answers queries, takes over, hands back."""

    stats: HumanStats

    def start_episode(self, env, seed: int) -> None:
        """A new episode begins (reset per-episode state; seed any randomness)."""

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """The action while the human has control."""

    def answer_query(self, ctx: PolicyContext) -> bool:
        """FIRE predicted a failure and halted: will the policy fail if it goes on? True = yes."""

    def takes_over(self, ctx: PolicyContext) -> bool:
        """While the policy runs unflagged: does the human stop it now (a missed failure)?"""

    def hands_back(self, ctx: PolicyContext) -> bool:
        """While correcting: give control back to the policy after this step?"""
