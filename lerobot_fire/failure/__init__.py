"""Failure prediction from per-step scores: FIRE's beta-consecutive rule and its adaptation."""

from lerobot_fire.failure.predictor import FailurePredictor, first_prediction_step

__all__ = ["FailurePredictor", "first_prediction_step"]
