"""The LeRobotDataset feature schema of a task: the env's observation keys under LeRobot's names."""

from __future__ import annotations

from lerobot_fire.envs import task_spec

STATE_KEY = "observation.state"
ENV_STATE_KEY = "observation.environment_state"
IMAGE_KEY = "observation.image"
ACTION_KEY = "action"
REWARD_KEY = "next.reward"
DONE_KEY = "next.done"
SUCCESS_KEY = "next.success"


def _vector(names) -> dict:
    return {"dtype": "float32", "shape": (len(names),), "names": list(names)}


def dataset_features(
    task: str,
    with_images: bool = False,
    image_size: int = 96,
    use_videos: bool = False,
    extra: dict[str, dict] | None = None,
) -> dict[str, dict]:
    """Features for ``LeRobotDataset.create``; ``extra`` adds per-frame features (flags, scores)."""
    spec = task_spec(task)
    features = {
        STATE_KEY: _vector(spec.agent_pos_names),
        ENV_STATE_KEY: _vector(spec.environment_state_names),
        ACTION_KEY: _vector(spec.action_names),
        REWARD_KEY: {"dtype": "float32", "shape": (1,), "names": None},
        DONE_KEY: flag_feature(),
        SUCCESS_KEY: flag_feature(),
    }
    if with_images:
        features[IMAGE_KEY] = {
            "dtype": "video" if use_videos else "image",
            "shape": (image_size, image_size, 3),
            "names": ["height", "width", "channels"],
        }
    for name, feature in (extra or {}).items():
        if name in features:
            raise ValueError(f"extra feature {name!r} clashes with a built-in feature.")
        features[name] = feature
    return features


def flag_feature() -> dict:
    """A per-frame boolean, shaped as LeRobot's own flags (``intervention``)."""
    return {"dtype": "bool", "shape": (1,), "names": None}


def scalar_feature() -> dict:
    return {"dtype": "float32", "shape": (1,), "names": None}
