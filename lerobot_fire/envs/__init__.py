"""The three FIRE tasks, registered with Gymnasium on import (ids ``lerobot_fire/<Task>-v0``)."""

from __future__ import annotations

import gymnasium as gym

from lerobot_fire.envs.base_env import FPS, OBS_TYPES, FireTaskEnv, TaskSpec
from lerobot_fire.envs.tasks import PickAndPlace6DofEnv, PickAndPlaceXYEnv, PushingXYEnv

NAMESPACE = "lerobot_fire"
TASK_CLASSES: dict[str, type[FireTaskEnv]] = {
    cls.spec_task.name: cls for cls in (PushingXYEnv, PickAndPlaceXYEnv, PickAndPlace6DofEnv)
}
TASK_NAMES: tuple[str, ...] = tuple(TASK_CLASSES)


def task_spec(task: str) -> TaskSpec:
    """The spec of a task by name (``PushingXY-v0`` or ``lerobot_fire/PushingXY-v0``)."""
    return task_class(task).spec_task


def task_class(task: str) -> type[FireTaskEnv]:
    name = task.removeprefix(f"{NAMESPACE}/")
    if name not in TASK_CLASSES:
        raise ValueError(f"Unknown task {task!r}. Known tasks: {', '.join(TASK_NAMES)}.")
    return TASK_CLASSES[name]


def gym_id(task: str) -> str:
    return f"{NAMESPACE}/{task_class(task).spec_task.name}"


def make(task: str, **kwargs) -> gym.Env:
    """``gymnasium.make`` for a task by short name, with a helpful error for unknown names."""
    return gym.make(gym_id(task), **kwargs)


def _register() -> None:
    for name, cls in TASK_CLASSES.items():
        env_id = f"{NAMESPACE}/{name}"
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point=f"{cls.__module__}:{cls.__name__}",
                max_episode_steps=cls.spec_task.horizon,
            )


_register()

__all__ = [
    "FPS",
    "NAMESPACE",
    "OBS_TYPES",
    "TASK_NAMES",
    "FireTaskEnv",
    "TaskSpec",
    "gym_id",
    "make",
    "task_class",
    "task_spec",
]
