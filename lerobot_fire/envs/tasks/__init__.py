"""The three FIRE tasks."""

from lerobot_fire.envs.tasks.pick_and_place_6dof import PickAndPlace6DofEnv
from lerobot_fire.envs.tasks.pick_and_place_xy import PickAndPlaceXYEnv
from lerobot_fire.envs.tasks.pushing_xy import PushingXYEnv

__all__ = ["PickAndPlace6DofEnv", "PickAndPlaceXYEnv", "PushingXYEnv"]
