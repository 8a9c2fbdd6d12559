"""The simulated human of FIRE.md: a scripted expert that judges the policy by looking ahead.

Look-ahead saves the whole simulator (physics and the env's Python state), rolls the
current policy forward to the horizon on the bare env (not through the TimeLimit
wrapper), reads the outcome and restores everything, so the episode it looked into is
left exactly as it was.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lerobot_fire.experts import ExpertConfig, make_expert
from lerobot_fire.humans.base import HumanStats, PolicyContext


@dataclass
class SimulatedHumanConfig:
    """The simulated human's duties and imperfections (FIRE.md, "The simulated human")."""

    expert: ExpertConfig = field(default_factory=ExpertConfig)
    notice_every: int = 10  # k: look ahead every k autonomous steps to catch missed failures
    reaction_delay: int = 0  # steps between foreseeing a failure and taking over
    answer_error_rate: float = 0.0  # chance that an answer to "will it fail?" is flipped
    min_correction_steps: int = 3  # drive at least this long before considering handing back
    handback_check_every: int = 2  # look ahead every this many correction steps
    max_correction_steps: int = 40  # hand back after this many steps whatever happens

    def __post_init__(self) -> None:
        if self.notice_every < 1 or self.handback_check_every < 1:
            raise ValueError("notice_every and handback_check_every must be >= 1.")
        if (
            self.reaction_delay < 0
            or self.min_correction_steps < 0
            or self.max_correction_steps < 1
        ):
            raise ValueError(
                "reaction_delay and min_correction_steps must be >= 0, max_correction_steps >= 1."
            )
        if not 0.0 <= self.answer_error_rate <= 1.0:
            raise ValueError(f"answer_error_rate must be in [0, 1], got {self.answer_error_rate}.")


class SimulatedHuman:
    """Deterministic under its seed: the expert's noise and answer errors draw from seeded generators."""

    def __init__(self, env, config: SimulatedHumanConfig | None = None, seed: int = 0):
        self.config = config or SimulatedHumanConfig()
        self.seed = seed
        self.expert = make_expert(env, self.config.expert, seed)
        self.stats = HumanStats()
        self._rng = np.random.default_rng(seed)
        self._since_look = 0
        self._delay_left: int | None = None

    def start_episode(self, env, seed: int) -> None:
        self.expert.reset(seed=seed)
        self._rng = np.random.default_rng([self.seed, seed])
        self._since_look = 0
        self._delay_left = None

    def act(self, observation) -> np.ndarray:
        return self.expert.act(observation)

    # -- judging by look-ahead ---------------------------------------------------------------
    def policy_would_succeed(self, ctx: PolicyContext) -> bool:
        """Roll the policy to the horizon from here on a saved copy of the sim; restore it."""
        env = ctx.env.unwrapped
        snap = env.snapshot()
        obs = ctx.observation
        success = False
        try:
            for _ in range(ctx.horizon - ctx.step):
                obs, _, _, _, info = env.step(ctx.policy_action(obs))
                self.stats.lookahead_steps += 1
                if info["is_success"]:
                    success = True
                    break
        finally:
            env.restore(snap)
            env.release(snap)
        return success

    def _maybe_flip(self, answer: bool) -> bool:
        if self.config.answer_error_rate > 0 and self._rng.random() < self.config.answer_error_rate:
            return not answer
        return answer

    def answer_query(self, ctx: PolicyContext) -> bool:
        self.stats.queries_answered += 1
        self._since_look = 0
        return self._maybe_flip(not self.policy_would_succeed(ctx))

    def takes_over(self, ctx: PolicyContext) -> bool:
        if self._delay_left is not None:  # already foresaw a failure; reacting
            if self._delay_left == 0:
                self._delay_left = None
                self.stats.takeovers_unprompted += 1
                return True
            self._delay_left -= 1
            return False
        self._since_look += 1
        if self._since_look < self.config.notice_every:
            return False
        self._since_look = 0
        if self.policy_would_succeed(ctx):
            return False
        if self.config.reaction_delay == 0:
            self.stats.takeovers_unprompted += 1
            return True
        self._delay_left = self.config.reaction_delay - 1
        return False

    def hands_back(self, ctx: PolicyContext) -> bool:
        self.stats.correction_steps += 1
        n, cfg = ctx.correction_steps, self.config
        if n >= cfg.max_correction_steps:
            return True
        if (
            n < cfg.min_correction_steps
            or (n - cfg.min_correction_steps) % cfg.handback_check_every
        ):
            return False
        back = self.policy_would_succeed(ctx)
        if back:
            self._since_look = 0
        return back
