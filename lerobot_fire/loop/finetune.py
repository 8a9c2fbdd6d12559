"""Retraining a wrapped LeRobot policy on D_E with its own objective, on FIRE's schedule.

FIRE.md's schedule for the MLP (``FireTrainer``) carries over: T small-step updates after
every episode, and every d new expert samples a full re-clone on all of D_E, warm-started
from the current weights, with early stopping on held-out episodes. The loss is the
policy's own ``forward(batch)`` (ACT: L1 on the action chunk + KL), on batches built the way
``lerobot-train`` builds them (``EpisodeBuffer.batch`` + the policy's saved preprocessor),
and one optimizer step mirrors ``lerobot_train.update_policy`` (gradient clipping from the
policy's optimizer preset, ``policy.update()`` when the policy has one).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from lerobot_fire.loop.buffers import EpisodeBuffer


@dataclass
class FinetuneConfig:
    """How a ``--policy.path`` policy is retrained on the aggregated expert data."""

    batch_size: int = 64
    updates_per_episode: int | None = (
        None  # T for the policy (None: --trainer.updates_per_episode, else the horizon)
    )
    clone_lr: float | None = None  # re-clone lr; None: the policy's optimizer preset lr
    update_lr_scale: float = 0.1  # per-episode lr = this x clone_lr (paper: 1e-4 vs 1e-3)
    clone_max_epochs: int = 100  # an epoch is one pass over the training part of D_E
    clone_patience: int = 5  # epochs without validation improvement before stopping
    clone_validation_fraction: float = 0.2  # of D_E's episodes (runs of expert frames), held out
    # Keep a per-episode update only if it does not raise the loss on the held-out episodes
    # (as --trainer.guard_policy_updates does for the fire MLP).
    guard_updates: bool = True

    def __post_init__(self) -> None:
        if self.batch_size < 1 or self.clone_max_epochs < 1 or self.clone_patience < 1:
            raise ValueError(
                "--finetune.batch_size, clone_max_epochs and clone_patience must be >= 1."
            )
        if self.updates_per_episode is not None and self.updates_per_episode < 0:
            raise ValueError("--finetune.updates_per_episode must be >= 0 (or null).")
        if not 0.0 < self.clone_validation_fraction < 1.0:
            raise ValueError("--finetune.clone_validation_fraction must be in (0, 1).")
        if self.update_lr_scale <= 0 or (self.clone_lr is not None and self.clone_lr <= 0):
            raise ValueError("--finetune.clone_lr and update_lr_scale must be > 0.")


class PolicyFinetuner:
    """Per-episode updates and warm-started re-clones of a LeRobot policy on an EpisodeBuffer."""

    def __init__(
        self,
        policy,
        preprocessor,
        episodes: EpisodeBuffer,
        config: FinetuneConfig,
        instruction: str = "",
        seed: int = 0,
    ):
        cfg = policy.config
        if cfg.reward_delta_indices is not None:
            raise ValueError(
                f"the {cfg.type} policy trains on rewards (reward_delta_indices); FIRE's expert "
                "data has actions only. Wrap an imitation policy (act, diffusion, vqbet, ...)."
            )
        self.policy = policy
        self.preprocessor = preprocessor
        self.episodes = episodes
        self.config = config
        self.instruction = instruction
        self.observation_deltas = _list_or_none(cfg.observation_delta_indices)
        self.action_deltas = _list_or_none(cfg.action_delta_indices)
        self.preset = cfg.get_optimizer_preset()
        self.clone_lr = config.clone_lr if config.clone_lr is not None else self.preset.lr
        self.update_lr = self.clone_lr * config.update_lr_scale
        self.generator = torch.Generator().manual_seed(seed)
        self.optimizer = self._optimizer(self.update_lr)

    def _optimizer(self, lr: float) -> torch.optim.Optimizer:
        """The policy's own optimizer (its preset and param groups), all lrs scaled to ``lr``."""
        optimizer = self.preset.build(self.policy.get_optim_params())
        if isinstance(optimizer, dict):
            raise ValueError(
                f"the {self.policy.config.type} policy uses several optimizers; FIRE fine-tuning "
                "supports policies with one (act, diffusion, vqbet, pi0, smolvla, ...)."
            )
        for group in optimizer.param_groups:
            group["lr"] = group["lr"] * lr / self.preset.lr
        return optimizer

    def _batch(self, indices: np.ndarray) -> dict:
        raw = self.episodes.batch(indices, self.observation_deltas, self.action_deltas)
        raw["task"] = [self.instruction] * len(indices)
        return self.preprocessor(raw)

    def _step(self, optimizer: torch.optim.Optimizer, indices: np.ndarray) -> float:
        """One optimizer step as ``lerobot_train.update_policy`` does it."""
        self.policy.train()
        loss, _ = self.policy.forward(self._batch(indices))
        loss.backward()
        clip = self.preset.grad_clip_norm
        torch.nn.utils.clip_grad_norm_(
            self.policy.parameters(), clip if clip and clip > 0 else float("inf")
        )
        optimizer.step()
        optimizer.zero_grad()
        if hasattr(self.policy, "update") and callable(self.policy.update):
            self.policy.update()
        return float(loss.item())

    def _sample(self, pool: np.ndarray) -> np.ndarray:
        pick = torch.randint(0, len(pool), (self.config.batch_size,), generator=self.generator)
        return pool[pick.numpy()]

    def update(self, steps: int) -> dict:
        """``steps`` updates on D_E at the small per-episode learning rate.

        With ``guard_updates`` and held-out episodes, the steps train on the other episodes
        and are undone if they raise the held-out loss.
        """
        if len(self.episodes) == 0 or steps == 0:
            return {}
        train, val = self.episodes.split(self.config.clone_validation_fraction)
        guard = self.config.guard_updates and not np.array_equal(train, val) and len(train) > 0
        if guard:
            before = self.validation_loss(val)
            saved = copy.deepcopy((self.policy.state_dict(), self.optimizer.state_dict()))
        pool = train if guard else np.arange(len(self.episodes))
        loss = float("nan")
        for _ in range(steps):
            loss = self._step(self.optimizer, self._sample(pool))
        self.policy.eval()
        info = {"bc_loss": loss}
        if guard:
            after = self.validation_loss(val)
            kept = after <= before
            if not kept:
                self.policy.load_state_dict(saved[0])
                self.optimizer.load_state_dict(saved[1])
            info.update(bc_val_loss=min(before, after), policy_update_kept=int(kept))
        return info

    @torch.no_grad()
    def validation_loss(self, indices: np.ndarray) -> float:
        """The eval-mode loss over ``indices``, with a fixed seed for policies that sample noise."""
        self.policy.eval()
        total, n = 0.0, 0
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)
            for start in range(0, len(indices), self.config.batch_size):
                chunk = indices[start : start + self.config.batch_size]
                loss, _ = self.policy.forward(self._batch(chunk))
                total += float(loss.item()) * len(chunk)
                n += len(chunk)
        return total / max(n, 1)

    def clone(self) -> dict:
        """Full retraining on all of D_E, warm-started, early stopping on held-out episodes."""
        cfg = self.config
        train, val = self.episodes.split(cfg.clone_validation_fraction)
        optimizer = self._optimizer(self.clone_lr)
        best = self.validation_loss(val)
        best_state, stale, epochs_run = copy.deepcopy(self.policy.state_dict()), 0, 0
        steps_per_epoch = max(1, -(-len(train) // cfg.batch_size))
        for epoch in range(1, cfg.clone_max_epochs + 1):
            epochs_run = epoch
            for _ in range(steps_per_epoch):
                self._step(optimizer, self._sample(train))
            current = self.validation_loss(val)
            if current < best - 1e-6:
                best, best_state, stale = current, copy.deepcopy(self.policy.state_dict()), 0
            else:
                stale += 1
                if stale >= cfg.clone_patience:
                    break
        self.policy.load_state_dict(best_state)
        self.policy.eval()
        # The per-episode optimizer restarts from the re-cloned weights (as FireTrainer's).
        self.optimizer = self._optimizer(self.update_lr)
        return {
            "clone_epochs": epochs_run,
            "clone_val_loss": best,
            "clone_pairs": len(self.episodes),
            "clone_episodes": self.episodes.num_episodes,
        }

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
        self.optimizer.load_state_dict(state["optimizer"])


def _list_or_none(x) -> list[int] | None:
    return None if x is None else [int(i) for i in x]


__all__ = ["FinetuneConfig", "PolicyFinetuner"]
