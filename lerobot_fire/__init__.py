"""FIRE for LeRobot. Importing this package registers the Gymnasium tasks."""

from lerobot_fire import envs  # noqa: F401  (registers lerobot_fire/<Task>-v0)

__version__ = "0.1.0"
