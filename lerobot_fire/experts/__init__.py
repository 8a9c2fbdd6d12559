"""Scripted experts, one per task, that can finish the task from any reasonable state."""

from __future__ import annotations

from lerobot_fire.envs import task_spec
from lerobot_fire.experts.base import ExpertConfig, ScriptedExpert
from lerobot_fire.experts.pick_and_place_6dof import PickAndPlace6DofExpert
from lerobot_fire.experts.pick_and_place_xy import PickAndPlaceXYExpert
from lerobot_fire.experts.pushing_xy import PushingXYExpert

EXPERTS: dict[str, type[ScriptedExpert]] = {
    "PushingXY-v0": PushingXYExpert,
    "PickAndPlaceXY-v0": PickAndPlaceXYExpert,
    "PickAndPlace6Dof-v0": PickAndPlace6DofExpert,
}


def make_expert(env, config: ExpertConfig | None = None, seed: int | None = None) -> ScriptedExpert:
    """The scripted expert for ``env``'s task."""
    name = task_spec(env.unwrapped.task.name).name
    return EXPERTS[name](env, config, seed)


__all__ = ["EXPERTS", "ExpertConfig", "ScriptedExpert", "make_expert"]
