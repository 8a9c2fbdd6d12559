"""FIRE for LeRobot."""

__version__ = "0.1.0"
