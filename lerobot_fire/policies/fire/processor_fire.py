"""Processors of the ``fire`` policy: LeRobot's defaults, keeping the expert flag in the batch."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, TransitionKey
from lerobot.processor.converters import batch_to_transition
from lerobot.processor.factory import (
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)

from lerobot_fire.policies.fire.configuration_fire import FireConfig


def make_fire_pre_post_processors(
    config: FireConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename, batch, device, normalize in; unnormalize, CPU out (as LeRobot's defaults).

    The input side's converter also carries the per-frame expert flag, which LeRobot's
    default converter would drop, so ``forward`` sees it.
    """
    s = make_default_policy_processor_steps(config, dataset_stats)
    pre, post = make_policy_processor_pipelines(
        input_steps=[s.rename_observations, s.add_batch_dim, s.to_device, s.normalize],
        output_steps=[s.unnormalize, s.to_cpu],
    )
    pre.to_transition = _keeping(config.expert_feature)
    return pre, post


def _keeping(key: str):
    def to_transition(batch: dict[str, Any]):
        transition = batch_to_transition(batch)
        if key in batch:
            extra = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
            extra[key] = batch[key]
            transition[TransitionKey.COMPLEMENTARY_DATA] = extra
        return transition

    return to_transition
