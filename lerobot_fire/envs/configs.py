"""The LeRobot env type ``fire``: ``--env.type=fire --env.task=PushingXY-v0`` in lerobot-eval/train."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGE, OBS_STATE

from lerobot_fire.envs import FPS, NAMESPACE, OBS_TYPES, task_spec


@EnvConfig.register_subclass("fire")
@dataclass
class FireEnvConfig(EnvConfig):
    """One of the three FIRE tasks. ``features`` follow from the task and ``obs_type``."""

    task: str | None = "PushingXY-v0"
    fps: int = FPS
    obs_type: str = "state"  # "state" or "pixels_state" (adds a camera image as observation.image)
    image_size: int = 96
    render_mode: str = "rgb_array"
    episode_length: int | None = None  # default: the task's horizon T
    terminate_on_success: bool = False
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
            "pixels": OBS_IMAGE,
        }
    )

    def __post_init__(self) -> None:
        spec = task_spec(self.task or "")  # an unknown task lists the known ones
        self.task = spec.name
        if self.obs_type not in OBS_TYPES:
            raise ValueError(
                f"--env.obs_type={self.obs_type!r} is not supported; use one of {OBS_TYPES}."
            )
        if self.fps != FPS:
            raise ValueError(
                f"--env.fps must be {FPS} (100 Hz physics, action repeat 10), got {self.fps}."
            )
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(spec.action_dim,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(len(spec.agent_pos_names),)),
            "environment_state": PolicyFeature(
                type=FeatureType.ENV, shape=(len(spec.environment_state_names),)
            ),
        }
        if self.obs_type == "pixels_state":
            self.features["pixels"] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3)
            )

    @property
    def package_name(self) -> str:
        return NAMESPACE

    @property
    def gym_id(self) -> str:
        return f"{NAMESPACE}/{self.task}"

    @property
    def gym_kwargs(self) -> dict:
        kwargs = {
            "obs_type": self.obs_type,
            "image_size": self.image_size,
            "render_mode": self.render_mode,
            "terminate_on_success": self.terminate_on_success,
        }
        if self.episode_length is not None:
            kwargs["max_episode_steps"] = self.episode_length
        return kwargs
