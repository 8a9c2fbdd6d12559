"""``FireConfig``: the ``fire`` policy type's settings, with the paper's values as defaults."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

from lerobot_fire.failure.predictor import validate_predictor_settings

# Per-frame bool feature (shape (1,)): True for expert frames (demonstrations, human corrections,
# the last pair of a successful episode), False for the policy's own frames. Datasets without
# it are all expert. The intervention loop writes it next to LeRobot's `intervention` flag.
EXPERT_FEATURE = "expert"
STATE_INPUTS = (OBS_STATE, OBS_ENV_STATE)
ACTIVATIONS = ("relu", "tanh", "elu", "gelu", "silu", "leaky_relu")


@PreTrainedConfig.register_subclass("fire")
@dataclass
class FireConfig(PreTrainedConfig):
    """The actor pi(s) and discriminator D(s, a) of FIRE, and the failure predictor's settings.

    Inputs are the state features (``observation.state`` and, when present,
    ``observation.environment_state``), concatenated; images are not used.
    """

    n_obs_steps: int = 1
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "STATE": NormalizationMode.MEAN_STD,
            "ENV": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MIN_MAX,  # [-1, 1], the range of the actor's tanh
        }
    )

    # Actor: MLP, 2 x 256, ReLU, tanh output (paper).
    actor_hidden_dims: list[int] = field(default_factory=lambda: [256, 256])
    actor_activation: str = "relu"
    # Discriminator: MLP, 2 x 256, tanh, sigmoid output (paper), WGAN-GP style gradient penalty.
    discriminator_hidden_dims: list[int] = field(default_factory=lambda: [256, 256])
    discriminator_activation: str = "tanh"
    gradient_penalty_coef: float = 10.0
    discriminator_loss_weight: float = 1.0
    expert_feature: str = EXPERT_FEATURE

    # Failure predictor: D < threshold for the last beta consecutive steps.
    threshold: float = 0.5
    beta: int = 20
    delta_fp: int = 1
    delta_fn: int = 3

    # Training presets: Adam, lr 1e-3 for full BC (paper); 1e-4 for per-episode updates in the loop.
    optimizer_lr: float = 1e-3
    optimizer_discriminator_lr: float = 1e-3
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0
    finetune_lr: float = 1e-4

    def __post_init__(self) -> None:
        super().__post_init__()
        validate_predictor_settings(self.threshold, self.beta, self.delta_fp, self.delta_fn)
        for name in ("actor_activation", "discriminator_activation"):
            if getattr(self, name) not in ACTIVATIONS:
                raise ValueError(
                    f"--policy.{name}={getattr(self, name)!r} is not one of {ACTIVATIONS}."
                )
        for name in ("actor_hidden_dims", "discriminator_hidden_dims"):
            dims = list(getattr(self, name))
            if not dims or any(int(d) < 1 for d in dims):
                raise ValueError(
                    f"--policy.{name} must be a non-empty list of positive sizes, got {dims}."
                )
            setattr(self, name, [int(d) for d in dims])
        if self.gradient_penalty_coef < 0 or self.discriminator_loss_weight < 0:
            raise ValueError("gradient_penalty_coef and discriminator_loss_weight must be >= 0.")
        if self.n_obs_steps != 1:
            raise ValueError(
                f"the fire policy sees one observation step; got n_obs_steps={self.n_obs_steps}."
            )

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None

    @property
    def state_input_keys(self) -> list[str]:
        return [k for k in STATE_INPUTS if k in (self.input_features or {})]

    @property
    def state_dim(self) -> int:
        return sum(self.input_features[k].shape[0] for k in self.state_input_keys)

    @property
    def action_dim(self) -> int:
        return self.output_features[ACTION].shape[0]

    def validate_features(self) -> None:
        inputs = self.input_features or {}
        if ACTION not in (self.output_features or {}):
            raise ValueError(
                "the fire policy needs an 'action' feature (float vector) in the dataset or env; "
                f"found outputs {list((self.output_features or {}).keys())}."
            )
        if len(self.output_features[ACTION].shape) != 1:
            raise ValueError(
                f"'action' must be a vector, got shape {self.output_features[ACTION].shape}."
            )
        if not self.state_input_keys:
            raise ValueError(
                f"the fire policy needs a state input ({' or '.join(STATE_INPUTS)}); "
                f"found inputs {list(inputs.keys())}. Record states (image-only datasets are not supported)."
            )
        for key in self.state_input_keys:
            ft = inputs[key]
            if ft.type not in (FeatureType.STATE, FeatureType.ENV) or len(ft.shape) != 1:
                raise ValueError(
                    f"{key} must be a state vector, got {ft.type} with shape {ft.shape}."
                )
