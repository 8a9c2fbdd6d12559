"""LeRobot's own commands on this plugin, as a user runs them: collect, lerobot-train, lerobot-eval."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}


def run(args: list[str], timeout: int = 300) -> subprocess.CompletedProcess:
    result = subprocess.run(args, capture_output=True, text=True, env=ENV, timeout=timeout)
    assert result.returncode == 0, (
        f"{args[0]} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    )
    return result


def test_collect_train_eval_round_trip(tmp_path):
    root = tmp_path / "demos"
    run(
        [
            str(BIN / "lerobot-fire-collect"),
            "--env.task=PushingXY-v0",
            "--num_episodes=5",
            "--seed=0",
            "--dataset.repo_id=local/it_demos",
            f"--dataset.root={root}",
            f"--output_dir={tmp_path / 'collect'}",
        ]
    )
    train_dir = tmp_path / "train"
    run(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=fire",
            "--dataset.repo_id=local/it_demos",
            f"--dataset.root={root}",
            "--steps=300",
            "--batch_size=64",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--wandb.enable=false",
            "--env_eval_freq=0",
            "--num_workers=0",
            "--save_freq=300",
            "--log_freq=100",
            "--seed=0",
            f"--output_dir={train_dir}",
        ]
    )
    model = train_dir / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((model / "config.json").read_text())
    assert config["type"] == "fire"
    eval_dir = tmp_path / "eval"
    run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={model}",
            "--env.type=fire",
            "--env.task=PushingXY-v0",
            "--eval.n_episodes=2",
            "--eval.batch_size=2",
            "--policy.device=cpu",
            "--seed=1000",
            f"--output_dir={eval_dir}",
        ]
    )
    info = json.loads((eval_dir / "eval_info.json").read_text())
    overall = info["overall"]
    assert overall["n_episodes"] == 2
    assert 0.0 <= overall["pc_success"] <= 100.0


def _flagged_dataset(tmp_path) -> tuple[str, Path]:
    """Two noise-free expert episodes (expert) and two random-action episodes (not expert)."""
    import gymnasium as gym

    from lerobot_fire.data import EpisodeRecorder
    from lerobot_fire.data.demonstrations import run_expert_episode
    from lerobot_fire.data.features import flag_feature
    from lerobot_fire.experts import ExpertConfig, make_expert

    root = tmp_path / "flagged"
    recorder = EpisodeRecorder.create(
        "PushingXY-v0", "local/flagged", root, extra_features={"expert": flag_feature()}
    )
    env = gym.make("lerobot_fire/PushingXY-v0")
    expert = make_expert(env, ExpertConfig(noise=0.0), seed=0)
    rng = np.random.default_rng(0)
    with recorder:
        for seed in (0, 1):
            run_expert_episode(
                env, expert, seed, on_step=lambda *s: recorder.add_step(*s, expert=True)
            )
            recorder.end_episode()
        for seed in (2, 3):
            obs, _ = env.reset(seed=seed)
            for t in range(20):
                action = rng.uniform(-1, 1, 2).astype(np.float32)
                nxt, r, _, _, info = env.step(action)
                recorder.add_step(obs, action, r, t == 19, info["is_success"], expert=False)
                obs = nxt
            recorder.end_episode()
    env.close()
    return "local/flagged", root


def test_expert_flag_reaches_forward_with_fresh_and_saved_processors(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_fire.policies.fire.configuration_fire import FireConfig

    repo_id, root = _flagged_dataset(tmp_path)
    ds = LeRobotDataset(repo_id, root=root)
    flags = np.array([bool(ds[i]["expert"]) for i in range(len(ds))])
    cfg = FireConfig(device="cpu")
    policy = make_policy(cfg, ds_meta=ds.meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    raw = next(iter(torch.utils.data.DataLoader(ds, batch_size=len(ds))))
    _, info = policy.forward(pre(dict(raw)))
    assert info["expert_fraction"] == pytest.approx(flags.mean())
    assert "d_loss" in info

    # lerobot-train --resume and --policy.path load LeRobot's saved pipeline, which drops the flag:
    # the policy then finds it by frame index.
    pre.save_pretrained(tmp_path / "proc")
    from lerobot.processor import PolicyProcessorPipeline

    saved = PolicyProcessorPipeline.from_pretrained(
        tmp_path / "proc", config_filename="policy_preprocessor.json"
    )
    batch = saved(dict(raw))
    assert "expert" not in batch
    _, info = policy.forward(batch)
    assert info["expert_fraction"] == pytest.approx(flags.mean())
    assert "d_loss" in info
