"""FIRE's failure predictor: D below a threshold for beta consecutive steps.

Pure Python on purpose: the loop, the evaluations and the tests drive it with plain
floats, and the policy only stores its state (beta) in its checkpoint.
"""

from __future__ import annotations

from collections.abc import Iterable


def validate_predictor_settings(threshold: float, beta: int, delta_fp: int, delta_fn: int) -> None:
    """Raise a ValueError naming the bad setting; shared by the predictor and the policy config."""
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must be in (0, 1) (D is a probability), got {threshold}.")
    if isinstance(beta, bool) or int(beta) != beta or beta < 1:
        raise ValueError(f"beta must be a whole number >= 1 (consecutive steps), got {beta}.")
    for name, delta in (("delta_fp", delta_fp), ("delta_fn", delta_fn)):
        if isinstance(delta, bool) or int(delta) != delta or delta < 0:
            raise ValueError(f"{name} must be a whole number >= 0, got {delta}.")


class FailurePredictor:
    """Predicts a failure when the last ``beta`` scores were all below ``threshold``.

    After a prediction the run of low scores starts again, so the human is not asked
    twice about the same stretch. A false alarm makes the predictor more patient
    (beta += delta_fp); a missed failure makes it quicker (beta -= delta_fn, never below 1).
    """

    def __init__(
        self, threshold: float = 0.5, beta: int = 20, delta_fp: int = 1, delta_fn: int = 3
    ):
        validate_predictor_settings(threshold, beta, delta_fp, delta_fn)
        self.threshold = float(threshold)
        self.beta = int(beta)
        self.delta_fp = int(delta_fp)
        self.delta_fn = int(delta_fn)
        self.low_steps = 0  # consecutive steps with D < threshold, this episode

    def reset(self) -> None:
        """Start of an episode: forget the run of low scores (beta is kept)."""
        self.low_steps = 0

    def step(self, d: float) -> bool:
        """Feed one step's D; True when a failure is predicted at this step."""
        if d != d:  # NaN
            raise ValueError("D is NaN; the discriminator's output must be a number in [0, 1].")
        self.low_steps = self.low_steps + 1 if d < self.threshold else 0
        if self.low_steps >= self.beta:
            self.low_steps = 0
            return True
        return False

    def false_positive(self) -> None:
        """The human said the policy would not fail."""
        self.beta += self.delta_fp

    def false_negative(self) -> None:
        """The human stopped a failure the predictor missed."""
        self.beta = max(1, self.beta - self.delta_fn)

    def state_dict(self) -> dict:
        return {"beta": self.beta, "low_steps": self.low_steps}

    def load_state_dict(self, state: dict) -> None:
        beta = int(state["beta"])
        validate_predictor_settings(self.threshold, beta, self.delta_fp, self.delta_fn)
        self.beta = beta
        self.low_steps = int(state.get("low_steps", 0))

    def __repr__(self) -> str:
        return (
            f"FailurePredictor(threshold={self.threshold}, beta={self.beta}, "
            f"delta_fp={self.delta_fp}, delta_fn={self.delta_fn})"
        )


def first_prediction_step(scores: Iterable[float], beta: int, threshold: float = 0.5) -> int | None:
    """The first step at which a fixed-beta predictor fires on ``scores``, or None (for ROC curves)."""
    predictor = FailurePredictor(threshold=threshold, beta=beta, delta_fp=0, delta_fn=0)
    for t, d in enumerate(scores):
        if predictor.step(float(d)):
            return t
    return None
