"""Humans in the loop: one protocol, several implementations."""

from lerobot_fire.humans.base import Human, HumanStats, PolicyContext
from lerobot_fire.humans.simulated import SimulatedHuman, SimulatedHumanConfig

HUMAN_TYPES = ("simulated", "keyboard", "gamepad")

__all__ = [
    "HUMAN_TYPES",
    "Human",
    "HumanStats",
    "PolicyContext",
    "SimulatedHuman",
    "SimulatedHumanConfig",
]
