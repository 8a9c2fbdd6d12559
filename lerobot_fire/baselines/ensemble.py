"""Ensemble doubt (EnsembleDAgger / HG-DAgger), the paper's failure-prediction baseline.

K BC actors (default 10), each the fire actor's architecture (``mlp`` from modeling_fire,
tanh output, normalized action space [-1, 1]), all trained on the *same* expert pairs
(those of a FIRE snapshot) with *different initialisations*, as the paper and
EnsembleDAgger do. Each member is trained exactly like FIRE's full re-clone
(``FireTrainer.clone``: Adam lr 1e-3, early stopping on a held-out 20 %); its seed sets both
its initial weights and its trainer's generator, so members also differ in their
minibatch order (they hold out the same episodes, the snapshot's validation episodes). ``bootstrap=True`` instead trains each
member on a resample (with replacement) of the pairs, the classic bagging variant.

Doubt at a state s: d(s) = || diag(C(s)) ||_2, C(s) the covariance of the K actions
(normalized space) at s, i.e. the 2-norm of the per-dimension sample variances
(``correction=1``, as ``numpy.cov``'s default). A failure is predicted when d(s) > threshold.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from lerobot_fire.loop.buffers import PairBuffer
from lerobot_fire.loop.trainer import FireTrainer, TrainerConfig
from lerobot_fire.policies.fire.configuration_fire import FireConfig
from lerobot_fire.policies.fire.modeling_fire import FirePolicy, mlp

DEFAULT_MEMBERS = 10
WEIGHTS_NAME = "model.safetensors"
CONFIG_NAME = "ensemble.json"


def ensemble_doubt(actions: Tensor, correction: int = 1) -> Tensor:
    """|| diag(cov) ||_2 over the ensemble axis: ``actions`` (K, B, A) -> doubt (B,)."""
    if actions.dim() != 3:
        raise ValueError(
            f"actions must be (members, batch, action_dim), got {tuple(actions.shape)}."
        )
    if actions.shape[0] <= correction:
        raise ValueError(
            f"doubt needs more than {correction} ensemble members, got {actions.shape[0]}."
        )
    variances = actions.var(dim=0, correction=correction)  # (B, A): the diagonal of C
    return variances.norm(p=2, dim=-1)


class BCEnsemble(nn.Module):
    """K actors; ``actions`` (K, B, A) in normalized space, ``doubt`` (B,), ``mean_action`` (B, A)."""

    def __init__(self, actors: Sequence[nn.Module], squash: bool = True, meta: dict | None = None):
        super().__init__()
        if len(actors) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(actors)}.")
        self.actors = nn.ModuleList(actors)
        self.squash = squash  # tanh on the outputs, as the fire actor
        self.meta = dict(meta or {})
        self.eval()

    @classmethod
    def build(
        cls,
        state_dim: int,
        action_dim: int,
        hidden_dims: Sequence[int] = (256, 256),
        activation: str = "relu",
        members: int = DEFAULT_MEMBERS,
    ) -> BCEnsemble:
        meta = {
            "state_dim": int(state_dim),
            "action_dim": int(action_dim),
            "hidden_dims": [int(h) for h in hidden_dims],
            "activation": activation,
            "members": int(members),
        }
        actors = [mlp(state_dim, list(hidden_dims), action_dim, activation) for _ in range(members)]
        return cls(actors, meta=meta)

    def __len__(self) -> int:
        return len(self.actors)

    @torch.no_grad()
    def actions(self, state: Tensor) -> Tensor:
        out = torch.stack([actor(state) for actor in self.actors])
        return torch.tanh(out) if self.squash else out

    @torch.no_grad()
    def doubt(self, state: Tensor) -> Tensor:
        return ensemble_doubt(self.actions(state))

    @torch.no_grad()
    def mean_action(self, state: Tensor) -> Tensor:
        return self.actions(state).mean(dim=0)

    # -- saving ------------------------------------------------------------------------------
    def save(self, directory: Path) -> Path:
        from safetensors.torch import save_file

        if not self.meta:
            raise ValueError(
                "only an ensemble made with BCEnsemble.build (or train_ensemble) saves."
            )
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        state = {k: v.contiguous() for k, v in self.state_dict().items()}
        save_file(state, str(directory / WEIGHTS_NAME))
        (directory / CONFIG_NAME).write_text(json.dumps(self.meta, indent=2))
        return directory

    @classmethod
    def load(cls, directory: Path) -> BCEnsemble:
        from safetensors.torch import load_file

        directory = Path(directory)
        meta = json.loads((directory / CONFIG_NAME).read_text())
        ensemble = cls.build(
            meta["state_dim"],
            meta["action_dim"],
            meta["hidden_dims"],
            meta["activation"],
            meta["members"],
        )
        ensemble.meta = meta
        ensemble.load_state_dict(load_file(str(directory / WEIGHTS_NAME)))
        ensemble.eval()
        return ensemble


def train_ensemble(
    config: FireConfig,
    expert: PairBuffer,
    members: int = DEFAULT_MEMBERS,
    seed: int = 0,
    trainer_config: TrainerConfig | None = None,
    bootstrap: bool = False,
) -> tuple[BCEnsemble, list[dict]]:
    """K actors of ``config``'s architecture, each cloned on ``expert`` (normalized pairs).

    Member k uses seed ``seed + k`` for its initial weights and its trainer; the global torch
    RNG is left as it was. Returns the ensemble and each member's clone info.
    """
    trainer_config = trainer_config or TrainerConfig()
    if len(expert) < 2:
        raise ValueError(f"training an ensemble needs at least 2 expert pairs, got {len(expert)}.")
    actors, infos = [], []
    for k in range(members):
        member_seed = seed + k
        data = _bootstrap(expert, member_seed) if bootstrap else expert
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(member_seed)
            policy = FirePolicy(config)
            info = FireTrainer(policy, trainer_config, seed=member_seed).clone(data)
        actors.append(policy.actor)
        infos.append({"member": k, "seed": member_seed, **info})
    meta = {
        "state_dim": config.state_dim,
        "action_dim": config.action_dim,
        "hidden_dims": list(config.actor_hidden_dims),
        "activation": config.actor_activation,
        "members": members,
        "seed": seed,
        "bootstrap": bootstrap,
        "expert_pairs": len(expert),
    }
    return BCEnsemble(actors, meta=meta), infos


def _bootstrap(expert: PairBuffer, seed: int) -> PairBuffer:
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(expert), len(expert))
    out = PairBuffer(expert.states.shape[1], expert.actions.shape[1], capacity=len(expert))
    for i in idx:
        out.add(expert.states[i], expert.actions[i], bool(expert.validation[i]))
    return out


class DoubtPredictor:
    """Predicts a failure at a step when the ensemble's doubt exceeds ``threshold``."""

    def __init__(self, threshold: float):
        if not np.isfinite(threshold):
            raise ValueError(f"the doubt threshold must be finite, got {threshold}.")
        self.threshold = float(threshold)

    def reset(self) -> None:
        pass  # memoryless

    def step(self, doubt: float) -> bool:
        if doubt != doubt:
            raise ValueError("doubt is NaN.")
        return float(doubt) > self.threshold


def first_doubt_step(doubts: Iterable[float], threshold: float) -> int | None:
    """The first step at which doubt > threshold, or None (the ensemble's per-episode firing)."""
    predictor = DoubtPredictor(threshold)
    for t, d in enumerate(doubts):
        if predictor.step(float(d)):
            return t
    return None


__all__ = [
    "BCEnsemble",
    "DoubtPredictor",
    "ensemble_doubt",
    "first_doubt_step",
    "train_ensemble",
]
