"""The learning side of Algorithm 1: per-episode D and policy updates, and the full re-clone."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from lerobot_fire.loop.buffers import PairBuffer
from lerobot_fire.policies.fire.modeling_fire import FirePolicy


@dataclass
class TrainerConfig:
    batch_size: int = 256
    updates_per_episode: int | None = (
        None  # T gradient steps for D and for pi after each episode (None: horizon)
    )
    policy_lr: float = 1e-4  # per-episode BC updates (paper)
    discriminator_lr: float = 1e-4
    clone_lr: float = 1e-3  # full BC re-clone (paper)
    clone_max_epochs: int = 200  # an epoch is one pass over the training part of D_E
    clone_patience: int = 10  # epochs without validation improvement before stopping
    clone_validation_fraction: float = 0.2  # of the expert episodes, held out (whole episodes)
    # Keep a per-episode policy update only if it does not raise the BC loss on the held-out
    # expert episodes; without it the T steps after every episode overfit D_E (docs/RESULTS.md).
    guard_policy_updates: bool = True

    def __post_init__(self) -> None:
        if not 0.0 < self.clone_validation_fraction < 1.0:
            raise ValueError("clone_validation_fraction must be in (0, 1).")
        if self.batch_size < 1 or self.clone_max_epochs < 1 or self.clone_patience < 1:
            raise ValueError("batch_size, clone_max_epochs and clone_patience must be >= 1.")


class FireTrainer:
    def __init__(self, policy: FirePolicy, config: TrainerConfig, seed: int = 0):
        self.policy = policy
        self.config = config
        self.generator = torch.Generator().manual_seed(seed)
        self.actor_optimizer = torch.optim.Adam(policy.actor.parameters(), lr=config.policy_lr)
        self.discriminator_optimizer = torch.optim.Adam(
            policy.discriminator.parameters(), lr=config.discriminator_lr
        )

    def update_discriminator(
        self, expert: PairBuffer, policy_pairs: PairBuffer, steps: int
    ) -> dict:
        """``steps`` Adam steps of BCE + gradient penalty on D_E vs D_pi minibatches."""
        if len(expert) == 0 or len(policy_pairs) == 0 or steps == 0:
            return {}
        self.policy.train()
        info: dict = {}
        for _ in range(steps):
            es, ea = expert.sample(self.config.batch_size, self.generator)
            ps, pa = policy_pairs.sample(self.config.batch_size, self.generator)
            loss, info = self.policy.discriminator_loss(es, ea, ps, pa)
            self.discriminator_optimizer.zero_grad()
            loss.backward()
            self.discriminator_optimizer.step()
        self.policy.eval()
        return info

    def _validation_loss(self, expert: PairBuffer, indices: np.ndarray) -> float:
        with torch.no_grad():
            s = torch.from_numpy(expert.states[indices])
            a = torch.from_numpy(expert.actions[indices])
            return float(self.policy.bc_loss(s, a).item())

    def update_policy(self, expert: PairBuffer, steps: int) -> dict:
        """``steps`` BC steps on D_E at the small per-episode learning rate.

        With ``guard_policy_updates`` and held-out episodes in D_E, the steps train on the
        other episodes and are undone if they raise the held-out loss.
        """
        if len(expert) == 0 or steps == 0:
            return {}
        train_idx, val_idx = expert.split()
        guard = self.config.guard_policy_updates and len(val_idx) > 0 and len(train_idx) > 0
        if guard:
            before = self._validation_loss(expert, val_idx)
            saved = copy.deepcopy(
                (self.policy.actor.state_dict(), self.actor_optimizer.state_dict())
            )
        self.policy.train()
        loss = torch.tensor(float("nan"))
        for _ in range(steps):
            s, a = expert.sample(
                self.config.batch_size, self.generator, train_idx if guard else None
            )
            loss = self.policy.bc_loss(s, a)
            self.actor_optimizer.zero_grad()
            loss.backward()
            self.actor_optimizer.step()
        self.policy.eval()
        info = {"bc_loss": float(loss.item())}
        if guard:
            after = self._validation_loss(expert, val_idx)
            kept = after <= before
            if not kept:
                self.policy.actor.load_state_dict(saved[0])
                self.actor_optimizer.load_state_dict(saved[1])
            info.update(bc_val_loss=min(before, after), policy_update_kept=int(kept))
        return info

    def clone(self, expert: PairBuffer) -> dict:
        """Full BC on all of D_E, warm-started, with early stopping on a held-out part of D_E.

        The held-out part is D_E's validation episodes; a buffer without any (or with
        nothing else) holds out a random ``clone_validation_fraction`` of its pairs instead.
        """
        cfg = self.config
        n = len(expert)
        train_idx, val_idx = (torch.from_numpy(i) for i in expert.split())
        if len(val_idx) == 0 or len(train_idx) == 0:
            perm = torch.randperm(n, generator=self.generator)
            n_val = max(1, int(round(n * cfg.clone_validation_fraction)))
            val_idx, train_idx = perm[:n_val], perm[n_val:]
        if len(train_idx) == 0:
            train_idx = val_idx
        states, actions = torch.from_numpy(expert.states), torch.from_numpy(expert.actions)
        vs, va = states[val_idx], actions[val_idx]
        ts, ta = states[train_idx], actions[train_idx]
        optimizer = torch.optim.Adam(self.policy.actor.parameters(), lr=cfg.clone_lr)
        actor = self.policy.actor

        def val_loss() -> float:
            with torch.no_grad():
                return float(self.policy.bc_loss(vs, va).item())

        best, best_state, stale, epochs_run = val_loss(), copy.deepcopy(actor.state_dict()), 0, 0
        self.policy.train()
        steps_per_epoch = max(1, -(-len(ts) // cfg.batch_size))
        for epoch in range(1, cfg.clone_max_epochs + 1):
            epochs_run = epoch
            for _ in range(steps_per_epoch):
                idx = torch.randint(0, len(ts), (cfg.batch_size,), generator=self.generator)
                loss = self.policy.bc_loss(ts[idx], ta[idx])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
            current = val_loss()
            if current < best - 1e-6:
                best, best_state, stale = current, copy.deepcopy(actor.state_dict()), 0
            else:
                stale += 1
                if stale >= cfg.clone_patience:
                    break
        actor.load_state_dict(best_state)
        self.policy.eval()
        # The per-episode optimizer restarts from the re-cloned weights.
        self.actor_optimizer = torch.optim.Adam(actor.parameters(), lr=cfg.policy_lr)
        return {"clone_epochs": epochs_run, "clone_val_loss": best, "clone_pairs": n}

    def state_dict(self) -> dict:
        return {
            "generator": self.generator.get_state(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "discriminator_optimizer": self.discriminator_optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.discriminator_optimizer.load_state_dict(state["discriminator_optimizer"])
