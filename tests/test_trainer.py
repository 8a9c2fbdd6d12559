"""FIRE's learning side: held-out expert episodes, the guarded per-episode updates, the re-clone."""

import numpy as np
import pytest
import torch

from lerobot_fire.loop.buffers import PairBuffer, is_validation_episode
from lerobot_fire.loop.session import PolicyArgs
from lerobot_fire.loop.trainer import FireTrainer, TrainerConfig
from lerobot_fire.policies.fire.modeling_fire import FirePolicy


@pytest.mark.parametrize(("episodes", "held_out"), [(50, 10), (15, 3), (4, 0), (5, 1)])
def test_validation_episodes_are_exactly_the_fraction(episodes, held_out):
    flags = [is_validation_episode(i, 0.2) for i in range(episodes)]
    assert sum(flags) == held_out
    # a stable rule: episode i is held out or not whatever comes after it
    assert flags == [is_validation_episode(i, 0.2) for i in range(2 * episodes)][:episodes]


def test_validation_flags_survive_state_dict_subset_and_old_states():
    buf = PairBuffer(3, 2, capacity=2)  # grows past its capacity
    for i in range(7):
        buf.add(np.full(3, i, np.float32), np.zeros(2, np.float32), validation=i % 3 == 0)
    train, val = buf.split()
    assert val.tolist() == [0, 3, 6] and train.tolist() == [1, 2, 4, 5]
    copy = PairBuffer(3, 2)
    copy.load_state_dict(buf.state_dict())
    assert np.array_equal(copy.validation, buf.validation)
    assert buf.subset(4).validation.tolist() == [True, False, False, True]
    old = {"states": buf.states, "actions": buf.actions}  # saved before pairs had flags
    copy.load_state_dict(old)
    assert len(copy) == 7 and not copy.validation.any()


def _trainer(guard=True, seed=0):
    cfg = PolicyArgs(actor_hidden_dims=[32, 32], discriminator_hidden_dims=[8]).fire_config(
        "PushingXY-v0"
    )
    torch.manual_seed(seed)
    policy = FirePolicy(cfg)
    policy.eval()
    trainer = FireTrainer(
        policy, TrainerConfig(batch_size=32, guard_policy_updates=guard, policy_lr=1e-2), seed=seed
    )
    return policy, trainer


def _pairs(train_action: float, val_action: float) -> PairBuffer:
    """Training and held-out pairs on the same states, with the given actions."""
    rng = np.random.default_rng(0)
    states = rng.normal(size=(40, 8)).astype(np.float32)
    buf = PairBuffer(8, 2)
    for validation, a in ((False, train_action), (True, val_action)):
        for s in states:
            buf.add(s, np.full(2, a, np.float32), validation)
    return buf


def _weights(policy):
    return [p.detach().clone() for p in policy.actor.parameters()]


def test_an_update_that_hurts_the_held_out_episodes_is_undone():
    policy, trainer = _trainer()
    data = _pairs(train_action=0.8, val_action=-0.8)  # training pulls away from validation
    before = _weights(policy)
    info = trainer.update_policy(data, steps=20)
    assert info["policy_update_kept"] == 0
    assert all(torch.equal(a, b) for a, b in zip(before, _weights(policy), strict=True))
    # without the guard the same steps train on everything and change the weights
    policy, trainer = _trainer(guard=False)
    before = _weights(policy)
    info = trainer.update_policy(data, steps=20)
    assert "policy_update_kept" not in info
    assert not all(torch.equal(a, b) for a, b in zip(before, _weights(policy), strict=True))


def test_an_update_that_helps_the_held_out_episodes_is_kept():
    policy, trainer = _trainer()
    data = _pairs(train_action=0.5, val_action=0.5)
    before = _weights(policy)
    info = trainer.update_policy(data, steps=20)
    assert info["policy_update_kept"] == 1 and info["bc_val_loss"] < 0.25
    assert not all(torch.equal(a, b) for a, b in zip(before, _weights(policy), strict=True))


def test_the_guarded_update_trains_only_on_the_training_episodes():
    policy, trainer = _trainer()
    data = _pairs(train_action=0.5, val_action=0.5)
    # poison the held-out pairs' states: had they been trained on, the loss would be huge
    data._states[40:80] *= 1e3
    data._actions[40:80] = -0.5
    info = trainer.update_policy(data, steps=30)
    assert info["bc_loss"] < 0.1


def test_clone_early_stops_on_the_held_out_episodes():
    policy, trainer = _trainer()
    data = _pairs(train_action=0.5, val_action=-0.5)
    info = trainer.clone(data)
    # the best held-out loss is reported, on exactly the held-out pairs
    _, val = data.split()
    with torch.no_grad():
        s, a = torch.from_numpy(data.states[val]), torch.from_numpy(data.actions[val])
        assert info["clone_val_loss"] == pytest.approx(float(policy.bc_loss(s, a)), rel=1e-5)
