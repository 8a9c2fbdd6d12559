"""Entry point for LeRobot's plugin discovery: importing it registers everything in lerobot_fire."""

import lerobot_fire  # noqa: F401
