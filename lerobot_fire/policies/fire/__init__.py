"""The ``fire`` policy type: a BC actor and a failure-predicting discriminator."""

from lerobot_fire.policies.fire.configuration_fire import EXPERT_FEATURE, FireConfig

__all__ = ["EXPERT_FEATURE", "FireConfig"]
