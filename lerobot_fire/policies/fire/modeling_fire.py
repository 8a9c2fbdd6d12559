"""``FirePolicy``: behavioural cloning actor plus a discriminator that scores (state, action) pairs.

Everything here works in the normalized space of LeRobot's processors: states are
standardized, actions are in [-1, 1]. D(s, a) in [0, 1] is high for expert-like pairs;
the failure predictor (``lerobot_fire.failure``) turns a run of low D into a prediction.
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from torch import Tensor, nn

from lerobot_fire.failure import FailurePredictor
from lerobot_fire.policies.fire.configuration_fire import FireConfig

_ACTIVATIONS = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
    "leaky_relu": nn.LeakyReLU,
}


def mlp(in_dim: int, hidden: list[int], out_dim: int, activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), _ACTIVATIONS[activation]()]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


class FirePolicy(PreTrainedPolicy):
    config_class = FireConfig
    name = "fire"

    def __init__(self, config: FireConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.state_keys = config.state_input_keys
        self.state_dims = [config.input_features[k].shape[0] for k in self.state_keys]
        state_dim, action_dim = sum(self.state_dims), config.action_dim
        self.actor = mlp(state_dim, config.actor_hidden_dims, action_dim, config.actor_activation)
        self.discriminator = mlp(
            state_dim + action_dim,
            config.discriminator_hidden_dims,
            1,
            config.discriminator_activation,
        )
        self.failure_predictor = FailurePredictor(
            config.threshold, config.beta, config.delta_fp, config.delta_fn
        )
        # The predictor's adapted beta travels in model.safetensors with the networks.
        self.register_buffer("predictor_beta", torch.tensor(config.beta, dtype=torch.long))
        self.register_load_state_dict_post_hook(FirePolicy._sync_predictor_after_load)
        # lerobot-train's saved pipelines drop unknown per-frame keys; keep the expert flag by index.
        self.register_buffer(
            "_expert_by_index", _expert_flags(dataset_meta, config.expert_feature), False
        )

    # -- inputs ------------------------------------------------------------------------------
    def state(self, batch: dict[str, Tensor]) -> Tensor:
        """The concatenated state inputs, checked against the sizes this policy was built for."""
        parts = []
        for key, dim in zip(self.state_keys, self.state_dims, strict=True):
            if key not in batch:
                raise KeyError(
                    f"batch has no {key!r}; this fire policy was trained on {self.state_keys}."
                )
            x = batch[key]
            if x.shape[-1] != dim:
                raise ValueError(
                    f"{key} has {x.shape[-1]} dims but this fire policy was trained with {dim}; "
                    "is it running on the task and features it was trained on?"
                )
            parts.append(x.reshape(x.shape[0], -1) if x.dim() > 2 else x)
        return torch.cat(parts, dim=-1).float()

    def _action(self, batch: dict[str, Tensor]) -> Tensor:
        a = batch[ACTION]
        if a.dim() == 3:  # (B, 1, A) from a chunked loader
            a = a[:, 0]
        if a.shape[-1] != self.config.action_dim:
            raise ValueError(
                f"action has {a.shape[-1]} dims but this fire policy was trained with {self.config.action_dim}."
            )
        return a.float()

    def expert_mask(self, batch: dict[str, Tensor]) -> Tensor:
        """Which frames are expert: the flag if present, else looked up by index, else all."""
        key = self.config.expert_feature
        batch_size = batch[ACTION].shape[0]
        if key in batch:
            flag = torch.as_tensor(batch[key]).reshape(batch_size, -1)[:, 0]
            return flag.to(self.predictor_beta.device).bool()
        if self._expert_by_index is not None and "index" in batch:
            index = (
                torch.as_tensor(batch["index"]).reshape(-1).long().to(self._expert_by_index.device)
            )
            return self._expert_by_index[index]
        return torch.ones(batch_size, dtype=torch.bool, device=self.predictor_beta.device)

    # -- networks ----------------------------------------------------------------------------
    def actor_action(self, state: Tensor) -> Tensor:
        return torch.tanh(self.actor(state))

    def discriminator_logits(self, state: Tensor, action: Tensor) -> Tensor:
        return self.discriminator(torch.cat([state, action], dim=-1)).squeeze(-1)

    @torch.no_grad()
    def score_pairs(self, batch: dict[str, Tensor]) -> Tensor:
        """D(s, a) in [0, 1] for the batch's (normalized) states and actions, shape (B,)."""
        return torch.sigmoid(self.discriminator_logits(self.state(batch), self._action(batch)))

    @torch.no_grad()
    def score_actor(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """The actor's (normalized) action for each state and its D, shapes (B, A) and (B,)."""
        state = self.state(batch)
        action = self.actor_action(state)
        return action, torch.sigmoid(self.discriminator_logits(state, action))

    # -- losses ------------------------------------------------------------------------------
    def bc_loss(self, state: Tensor, action: Tensor) -> Tensor:
        return F.mse_loss(self.actor_action(state), action)

    def discriminator_loss(
        self,
        expert_state: Tensor,
        expert_action: Tensor,
        policy_state: Tensor,
        policy_action: Tensor,
    ) -> tuple[Tensor, dict[str, float]]:
        """Balanced BCE (expert = 1, policy = 0) plus the gradient penalty on interpolated pairs."""
        expert_x = torch.cat([expert_state, expert_action], dim=-1)
        policy_x = torch.cat([policy_state, policy_action], dim=-1)
        expert_logits = self.discriminator(expert_x).squeeze(-1)
        policy_logits = self.discriminator(policy_x).squeeze(-1)
        bce = F.binary_cross_entropy_with_logits(
            expert_logits, torch.ones_like(expert_logits)
        ) + F.binary_cross_entropy_with_logits(policy_logits, torch.zeros_like(policy_logits))
        gp = self.gradient_penalty(expert_x, policy_x)
        loss = bce + self.config.gradient_penalty_coef * gp
        info = {
            "d_bce": bce.item(),
            "d_gradient_penalty": gp.item(),
            "d_expert_mean": torch.sigmoid(expert_logits).mean().item(),
            "d_policy_mean": torch.sigmoid(policy_logits).mean().item(),
        }
        return loss, info

    def gradient_penalty(self, expert_x: Tensor, policy_x: Tensor) -> Tensor:
        """E[(||grad_x D_logit(x)|| - 1)^2] at random points between expert and policy pairs."""
        n = min(len(expert_x), len(policy_x))
        expert_x = expert_x[torch.randperm(len(expert_x), device=expert_x.device)[:n]]
        policy_x = policy_x[torch.randperm(len(policy_x), device=policy_x.device)[:n]]
        eps = torch.rand(n, 1, device=expert_x.device)
        x = (eps * expert_x + (1 - eps) * policy_x).detach().requires_grad_(True)
        out = self.discriminator(x).sum()
        (grad,) = torch.autograd.grad(out, x, create_graph=True)
        return ((grad.norm(2, dim=-1) - 1.0) ** 2).mean()

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """BC loss on expert frames plus the discriminator loss on expert vs non-expert frames."""
        state, action = self.state(batch), self._action(batch)
        expert = self.expert_mask(batch)
        n_expert, n_policy = int(expert.sum()), int((~expert).sum())
        zero = state.sum() * 0.0
        bc = self.bc_loss(state[expert], action[expert]) if n_expert else zero
        info: dict[str, float] = {"bc_loss": bc.item(), "expert_fraction": n_expert / len(expert)}
        loss = bc
        if n_expert and n_policy and self.config.discriminator_loss_weight > 0:
            d_loss, d_info = self.discriminator_loss(
                state[expert], action[expert], state[~expert], action[~expert]
            )
            loss = loss + self.config.discriminator_loss_weight * d_loss
            info["d_loss"] = d_loss.item()
            info.update(d_info)
        return loss, info

    # -- acting ------------------------------------------------------------------------------
    def get_optim_params(self) -> list[dict]:
        return [
            {"params": list(self.actor.parameters())},
            {
                "params": list(self.discriminator.parameters()),
                "lr": self.config.optimizer_discriminator_lr,
            },
        ]

    def reset(self) -> None:
        self.failure_predictor.reset()

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        return self.actor_action(self.state(batch)).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        return self.actor_action(self.state(batch))

    # -- saving ------------------------------------------------------------------------------
    def _save_pretrained(self, save_directory: Path, state_dict=None) -> None:
        self.predictor_beta.fill_(self.failure_predictor.beta)
        if state_dict is not None and "predictor_beta" in state_dict:
            state_dict["predictor_beta"] = self.predictor_beta.clone()
        super()._save_pretrained(save_directory, state_dict=state_dict)

    @classmethod
    def from_pretrained(
        cls, pretrained_name_or_path, *, config: FireConfig | None = None, **kwargs
    ):
        try:
            return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)
        except RuntimeError as err:
            if "size mismatch" in str(err):
                raise ValueError(
                    f"the checkpoint at {pretrained_name_or_path} has other state or action sizes than "
                    "the config it is loaded with; load it with its own config (no config= override) "
                    f"or retrain for these features. ({err})"
                ) from err
            raise

    @staticmethod
    def _sync_predictor_after_load(module: FirePolicy, incompatible_keys) -> None:
        module.failure_predictor.beta = int(module.predictor_beta.item())


def _expert_flags(dataset_meta, key: str) -> Tensor | None:
    """The dataset's per-frame expert flags indexed by global frame index (None without the feature)."""
    if dataset_meta is None or key not in getattr(dataset_meta, "features", {}):
        return None
    import pandas as pd

    root = Path(dataset_meta.root)
    files = sorted((root / "data").glob("**/*.parquet"))
    if not files:
        logging.warning(
            "dataset at %s has no data files; the %r flags are not available", root, key
        )
        return None
    frames = pd.concat([pd.read_parquet(f, columns=["index", key]) for f in files])
    index = torch.as_tensor(frames["index"].to_numpy(), dtype=torch.long)
    values = torch.as_tensor([bool(np_first(v)) for v in frames[key]], dtype=torch.bool)
    table = torch.ones(int(index.max()) + 1, dtype=torch.bool)
    table[index] = values
    return table


def np_first(value):
    """A bool feature of shape (1,) is stored as a one-element list in parquet; take its element."""
    try:
        return value[0]
    except (TypeError, IndexError):
        return value
