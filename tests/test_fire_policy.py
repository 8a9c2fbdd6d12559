"""The fire policy: actor and discriminator shapes, learning, gradient penalty, saving, errors."""

import numpy as np
import pytest
import torch
from demo_data import pushing_demos  # noqa: F401  (fixture)
from lerobot.configs import FeatureType, PolicyFeature
from sklearn.metrics import roc_auc_score

import lerobot_policy_fire  # noqa: F401  (registers the policy type)
from lerobot_fire.policies.fire.configuration_fire import FireConfig
from lerobot_fire.policies.fire.modeling_fire import FirePolicy

STATE, ENV, ACT = 3, 4, 2


def make_config(**kwargs) -> FireConfig:
    return FireConfig(
        device="cpu",
        input_features={
            "observation.state": PolicyFeature(FeatureType.STATE, (STATE,)),
            "observation.environment_state": PolicyFeature(FeatureType.ENV, (ENV,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (ACT,))},
        **kwargs,
    )


def batch(n, generator, expert=None):
    b = {
        "observation.state": torch.randn(n, STATE, generator=generator),
        "observation.environment_state": torch.randn(n, ENV, generator=generator),
        "action": torch.rand(n, ACT, generator=generator) * 2 - 1,
    }
    if expert is not None:
        b["expert"] = expert.reshape(n, 1)
    return b


def test_shapes_and_gradients_reach_both_networks():
    torch.manual_seed(0)
    policy = FirePolicy(make_config())
    g = torch.Generator().manual_seed(0)
    b = batch(32, g, expert=torch.arange(32) % 2 == 0)
    assert policy.select_action(b).shape == (32, ACT)
    assert policy.predict_action_chunk(b).shape == (32, 1, ACT)
    assert torch.all(policy.select_action(b).abs() <= 1)
    d = policy.score_pairs(b)
    assert d.shape == (32,) and torch.all((d >= 0) & (d <= 1))
    action, d_actor = policy.score_actor(b)
    assert action.shape == (32, ACT) and d_actor.shape == (32,)
    loss, info = policy.forward(b)
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.actor.parameters())
    assert all(
        p.grad is not None and p.grad.abs().sum() > 0 for p in policy.discriminator.parameters()
    )
    for key in ("bc_loss", "d_loss", "d_expert_mean", "d_policy_mean", "d_gradient_penalty"):
        assert isinstance(info[key], float)


def test_without_expert_flag_everything_is_expert_and_only_bc_trains():
    policy = FirePolicy(make_config())
    b = batch(16, torch.Generator().manual_seed(1))
    loss, info = policy.forward(b)
    assert info["expert_fraction"] == 1.0 and "d_loss" not in info
    loss.backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in policy.discriminator.parameters())


def test_bc_loss_goes_down_on_scripted_demonstrations(pushing_demos):  # noqa: F811
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    ds = LeRobotDataset(pushing_demos["repo_id"], root=pushing_demos["root"])
    torch.manual_seed(0)
    cfg = FireConfig(device="cpu")
    policy = make_policy(cfg, ds_meta=ds.meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    loader = torch.utils.data.DataLoader(ds, batch_size=len(ds), shuffle=False)
    full = pre(next(iter(loader)))
    opt = torch.optim.Adam(policy.actor.parameters(), lr=1e-3)
    first = policy.forward(full)[1]["bc_loss"]
    for _ in range(300):
        opt.zero_grad()
        policy.forward(full)[0].backward()
        opt.step()
    last = policy.forward(full)[1]["bc_loss"]
    assert last < 0.2 * first, (first, last)


def test_discriminator_separates_two_action_distributions():
    """Expert: a = tanh(W s / 2) + noise; non-expert: the mirrored action -a + noise, same states."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    w = torch.randn(STATE + ENV, ACT, generator=g)

    def pairs(n):
        b = batch(n, g)
        s = torch.cat([b["observation.state"], b["observation.environment_state"]], -1)
        a = torch.tanh(s @ w / 2)
        noisy = lambda x: (x + 0.05 * torch.randn(n, ACT, generator=g)).clamp(-1, 1)  # noqa: E731
        return {**b, "action": noisy(a)}, {**b, "action": noisy(-a)}

    policy = FirePolicy(make_config())
    opt = torch.optim.Adam(policy.discriminator.parameters(), lr=1e-3)
    for _ in range(400):
        expert, other = pairs(128)
        loss, _ = policy.discriminator_loss(
            policy.state(expert), expert["action"], policy.state(other), other["action"]
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
    expert, other = pairs(500)  # held out
    scores = torch.cat([policy.score_pairs(expert), policy.score_pairs(other)]).numpy()
    labels = np.r_[np.ones(500), np.zeros(500)]
    assert roc_auc_score(labels, scores) > 0.95


def test_gradient_penalty_is_active():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(2)
    b = batch(64, g, expert=torch.arange(64) < 32)
    with_gp = FirePolicy(make_config(gradient_penalty_coef=10.0))
    without = FirePolicy(make_config(gradient_penalty_coef=0.0))
    without.load_state_dict(with_gp.state_dict())
    torch.manual_seed(1)
    loss_gp, info = with_gp.forward(b)
    torch.manual_seed(1)
    loss_plain, _ = without.forward(b)
    assert info["d_gradient_penalty"] > 0
    assert loss_gp.item() == pytest.approx(
        loss_plain.item() + 10.0 * info["d_gradient_penalty"], rel=1e-5
    )
    # the penalty alone pushes D's weights
    e = with_gp.state(b)[:32]
    x_e = torch.cat([e, b["action"][:32]], -1)
    x_p = torch.cat([with_gp.state(b)[32:], b["action"][32:]], -1)
    with_gp.zero_grad()
    with_gp.gradient_penalty(x_e, x_p).backward()
    first_layer = with_gp.discriminator[0].weight
    assert first_layer.grad is not None and first_layer.grad.abs().sum() > 0


def test_save_and_load_give_identical_outputs_and_keep_beta(tmp_path):
    torch.manual_seed(0)
    policy = FirePolicy(make_config(beta=20))
    policy.failure_predictor.false_negative()  # beta 17
    policy.save_pretrained(tmp_path / "model")
    loaded = FirePolicy.from_pretrained(tmp_path / "model")
    b = batch(8, torch.Generator().manual_seed(3))
    torch.testing.assert_close(loaded.select_action(b), policy.select_action(b), rtol=0, atol=0)
    torch.testing.assert_close(loaded.score_pairs(b), policy.score_pairs(b), rtol=0, atol=0)
    assert loaded.failure_predictor.beta == 17
    assert loaded.config.type == "fire"


def test_dims_that_disagree_with_the_checkpoint_are_named(tmp_path):
    policy = FirePolicy(make_config())
    b = batch(4, torch.Generator().manual_seed(4))
    b["observation.state"] = torch.zeros(4, STATE + 1)
    with pytest.raises(
        ValueError, match="observation.state has 4 dims but this fire policy was trained with 3"
    ):
        policy.select_action(b)
    b = batch(4, torch.Generator().manual_seed(4))
    b["action"] = torch.zeros(4, ACT + 1)
    with pytest.raises(ValueError, match="action has 3 dims"):
        policy.score_pairs(b)
    policy.save_pretrained(tmp_path / "m")
    other = make_config()
    other.output_features = {"action": PolicyFeature(FeatureType.ACTION, (ACT + 3,))}
    with pytest.raises(ValueError, match="other state or action sizes"):
        FirePolicy.from_pretrained(tmp_path / "m", config=other)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"threshold": 1.0}, "threshold"),
        ({"beta": 0}, "beta must be a whole number >= 1"),
        ({"delta_fp": -1}, "delta_fp"),
        ({"delta_fn": -1}, "delta_fn"),
        ({"actor_activation": "sigmoidish"}, "actor_activation"),
    ],
)
def test_bad_config_values_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_config(**kwargs)


def test_missing_state_or_action_features_are_named():
    no_state = FireConfig(
        device="cpu",
        input_features={"observation.image": PolicyFeature(FeatureType.VISUAL, (3, 8, 8))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
    )
    with pytest.raises(ValueError, match="needs a state input"):
        FirePolicy(no_state)
    no_action = FireConfig(
        device="cpu",
        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (2,))},
        output_features={},
    )
    with pytest.raises(ValueError, match="needs an 'action' feature"):
        FirePolicy(no_action)
