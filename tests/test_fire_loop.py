"""FIRE's loop: bookkeeping of Algorithm 1, re-clone timing, the session dataset, resume, crashes."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from lerobot_fire.cli.run import DemoArgs, HumanArgs, RunConfig, run
from lerobot_fire.experts import ExpertConfig
from lerobot_fire.humans import HumanStats, SimulatedHumanConfig
from lerobot_fire.loop.algorithm import FireLoop, LoopConfig
from lerobot_fire.loop.buffers import PairBuffer
from lerobot_fire.loop.normalization import Normalization
from lerobot_fire.loop.session import (
    Budget,
    PolicyArgs,
    frame_stats,
    frames_from_expert_episode,
)
from lerobot_fire.loop.trainer import FireTrainer, TrainerConfig
from lerobot_fire.policies.fire.modeling_fire import FirePolicy


@pytest.fixture(autouse=True)
def offline(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    torch.set_num_threads(1)


class ScriptedHuman:
    """Answers and takeovers from lists; drives with zeros; hands back after ``hold`` steps."""

    def __init__(self, answers=(), takeovers=(), hold=3):
        self.answers, self.takeovers, self.hold = list(answers), set(takeovers), hold
        self.stats = HumanStats()
        self.asked_at = []

    def start_episode(self, env, seed):
        pass

    def act(self, obs):
        return np.zeros(2, np.float32)

    def answer_query(self, ctx):
        self.asked_at.append(ctx.step)
        return self.answers.pop(0)

    def takes_over(self, ctx):
        return ctx.step in self.takeovers

    def hands_back(self, ctx):
        return ctx.correction_steps >= self.hold


def small_loop(human, d_values, beta=3, warmed=True):
    """A loop on PushingXY whose D is replaced by a scripted sequence of scores."""
    env = gym.make("lerobot_fire/PushingXY-v0")
    demos, _ = frames_from_expert_episode(
        env,
        __import__("lerobot_fire.experts", fromlist=["x"]).make_expert(
            env, ExpertConfig(noise=0.0), 0
        ),
        0,
    )
    stats = frame_stats(demos)
    cfg = PolicyArgs(actor_hidden_dims=[16], discriminator_hidden_dims=[16], beta=beta).fire_config(
        "PushingXY-v0"
    )
    policy = FirePolicy(cfg)
    norm = Normalization(cfg, stats)
    trainer = FireTrainer(policy, TrainerConfig(batch_size=8, updates_per_episode=2), seed=0)
    expert, policy_pairs = PairBuffer(8, 2), PairBuffer(8, 2)
    loop = FireLoop(
        env,
        policy,
        norm,
        trainer,
        human,
        LoopConfig(warmup_policy_pairs=0, reclone_every=10),
        expert,
        policy_pairs,
    )
    if warmed:
        loop.counters.discriminator_updates = 1
    scores = iter(d_values)
    original = loop._actor

    def scripted_actor(state_n):
        action, _ = original(state_n)
        return action, next(scores, 0.9)

    loop._actor = scripted_actor
    return loop, env


def test_query_answers_drive_beta_and_control():
    # low D from the start: beta=3 -> predicted at step 2; "no" (false positive) -> beta 4,
    # next prediction 4 steps later at step 6; "yes" -> the human drives 3 steps and hands back.
    human = ScriptedHuman(answers=[False, True], hold=3)
    loop, env = small_loop(human, [0.1] * 10 + [0.9] * 100, beta=3)
    result = loop.run_episode(seed=1)
    frames = result.frames
    assert human.asked_at == [2, 6]
    assert [f.failure_predicted for f in frames[:8]] == [
        False,
        False,
        True,
        False,
        False,
        False,
        True,
        False,
    ]
    assert loop.policy.failure_predictor.beta == 4
    assert (result.false_positives, result.true_positives, result.false_negatives) == (1, 1, 0)
    assert [f.intervention for f in frames[:10]] == [False] * 6 + [True] * 3 + [False]
    assert all(f.expert == f.intervention for f in frames[:-1])
    assert [f.beta for f in frames[:8]] == [3, 3, 3, 4, 4, 4, 4, 4]
    n_expert = sum(f.expert for f in frames)
    assert len(loop.expert_pairs) == n_expert and len(loop.policy_pairs) == len(frames) - n_expert
    assert loop.counters.expert_samples == n_expert and loop.counters.env_steps == len(frames)
    env.close()


def test_missed_failure_lowers_beta_never_below_one():
    human = ScriptedHuman(takeovers={4}, hold=2)
    loop, env = small_loop(human, [0.9] * 200, beta=2)
    result = loop.run_episode(seed=1)
    assert result.false_negatives == 1 and result.queries == 0
    assert loop.policy.failure_predictor.beta == 1  # 2 - 3, floored at 1
    assert [f.intervention for f in result.frames[3:7]] == [False, True, True, False]
    env.close()


def test_no_prediction_before_warm_up():
    human = ScriptedHuman(takeovers={1})
    loop, env = small_loop(human, [0.0] * 200, beta=1, warmed=False)
    result = loop.run_episode(seed=1)
    assert result.queries == 0 and result.correction_steps == 0
    assert not any(f.failure_predicted for f in result.frames)
    env.close()


def test_last_pair_of_a_successful_episode_goes_to_the_expert_data():
    from lerobot_fire.experts import make_expert

    env = gym.make("lerobot_fire/PushingXY-v0")
    loop, env = small_loop(ScriptedHuman(), [0.9] * 200)
    expert = make_expert(loop.env, ExpertConfig(noise=0.0), 0)
    loop.policy_action = None  # not used: the "policy" below is the expert
    loop._actor = lambda s: (loop.norm.action(expert.clean_action()), 0.9)
    result = loop.run_episode(seed=2)
    assert result.success
    assert [f.expert for f in result.frames] == [False] * (len(result.frames) - 1) + [True]
    assert len(loop.expert_pairs) == 1 and len(loop.policy_pairs) == len(result.frames) - 1
    assert loop.counters.expert_samples == 1
    env.close()


def test_every_fifth_episode_s_expert_pairs_are_held_out():
    # the human drives 3 steps from step 0; episodes 0-3 train, episode 4 is held out
    loop, env = small_loop(ScriptedHuman(takeovers={0}, hold=3), [0.9] * 200)
    flags = []
    for i in range(5):
        start = len(loop.expert_pairs)
        loop.run_episode(seed=i)
        flags.append(set(loop.expert_pairs.validation[start:].tolist()))
    assert flags == [{False}] * 4 + [{True}]
    env.close()


def test_reclone_every_d_new_expert_samples_and_d_after_warm_up():
    human = ScriptedHuman(answers=[True] * 50, hold=4)
    loop, env = small_loop(human, [0.0] * 10_000, beta=1)
    loop.config.warmup_policy_pairs = 10**6  # D does not train yet
    for pair in np.random.default_rng(0).normal(size=(20, 10)).astype(np.float32):
        loop.expert_pairs.add(pair[:8], np.tanh(pair[8:]))
    loop.run_episode(seed=3)
    info = loop.learn()
    assert "d_bce" not in info and loop.counters.discriminator_updates == 1  # set by small_loop
    grown = loop.counters.expert_samples
    assert grown >= 10 and loop.counters.reclones == 1 and "clone_epochs" in info
    assert loop.counters.expert_at_last_clone == grown
    loop.config.warmup_policy_pairs = 0
    for pair in np.random.default_rng(1).normal(size=(20, 10)).astype(np.float32):
        loop.policy_pairs.add(pair[:8], np.tanh(pair[8:]))
    info = loop.learn()
    assert "d_bce" in info and loop.counters.reclones == 1  # no new expert samples: no re-clone
    env.close()


def tiny_config(out: Path, episodes: int, **kwargs) -> RunConfig:
    return RunConfig(
        demos=DemoArgs(num_episodes=2, expert=ExpertConfig(noise=0.5)),
        policy=PolicyArgs(actor_hidden_dims=[32, 32], discriminator_hidden_dims=[32, 32], beta=3),
        loop=LoopConfig(warmup_policy_pairs=40, reclone_every=30),
        trainer=TrainerConfig(
            batch_size=32, updates_per_episode=5, clone_max_epochs=20, clone_patience=3
        ),
        human=HumanArgs(simulated=SimulatedHumanConfig(notice_every=5)),
        budget=Budget(env_steps=None, episodes=episodes),
        checkpoint_fractions=[0.5],
        eval_episodes=0,
        output_dir=str(out),
        **kwargs,
    )


def metric_lines(out: Path) -> list[dict]:
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    for r in rows:
        r.pop("wall_s")
    return rows


def test_session_dataset_checkpoints_and_resume_match_an_uninterrupted_run(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    straight = tmp_path / "straight"
    summary = run(tiny_config(straight, episodes=6), progress=False)
    assert summary["episodes"] == 6
    cut = tmp_path / "cut"
    run(tiny_config(cut, episodes=3), progress=False)
    cfg = tiny_config(cut, episodes=6, resume=True)
    run(cfg, progress=False)
    assert metric_lines(cut) == metric_lines(straight)

    ds = LeRobotDataset("local/fire_pushing_xy_session", root=cut / "dataset")
    assert ds.num_episodes == 2 + 6  # demonstrations + loop episodes
    for key in ("intervention", "expert", "discriminator_score", "failure_predicted", "beta"):
        assert key in ds.features
    frames = ds.hf_dataset.with_format("numpy")[:]
    expert = np.asarray(frames["expert"]).reshape(-1)
    intervention = np.asarray(frames["intervention"]).reshape(-1)
    episode = np.asarray(frames["episode_index"])
    assert (
        expert[episode < 2].all() and not intervention[episode < 2].any()
    )  # demos: expert, not intervention
    assert (expert >= intervention).all()  # every intervention step is expert data
    assert (
        tmp_path / "straight" / "checkpoints" / "000003" / "pretrained_model" / "config.json"
    ).exists()
    assert (
        straight / "checkpoints" / "last" / "pretrained_model" / "policy_preprocessor.json"
    ).exists()
    assert (straight / "success_curves.png").stat().st_size > 10_000

    # LeRobot's own training path reads the flags: the fire policy trains its D on this dataset.
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_fire.policies.fire.configuration_fire import FireConfig

    pcfg = FireConfig(device="cpu")
    policy = make_policy(pcfg, ds_meta=ds.meta)
    pre, _ = make_pre_post_processors(pcfg, dataset_stats=ds.meta.stats)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=len(ds))))
    _, info = policy.forward(pre(batch))
    assert "d_loss" in info and info["expert_fraction"] == pytest.approx(expert.mean())


def test_ctrl_c_keeps_finished_episodes_and_resume_continues(tmp_path, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "run"
    calls = {"n": 0}
    original = FireLoop.run_episode

    def interrupted(self, seed):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return original(self, seed)

    monkeypatch.setattr(FireLoop, "run_episode", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run(tiny_config(out, episodes=5), progress=False)
    assert (
        LeRobotDataset("local/fire_pushing_xy_session", root=out / "dataset").num_episodes == 2 + 2
    )
    with pytest.raises(FileExistsError, match="--resume=true"):
        run(tiny_config(out, episodes=5), progress=False)
    monkeypatch.setattr(FireLoop, "run_episode", original)
    run(tiny_config(out, episodes=5, resume=True), progress=False)
    assert (
        LeRobotDataset("local/fire_pushing_xy_session", root=out / "dataset").num_episodes == 2 + 5
    )
    assert len(metric_lines(out)) == 5


def test_hard_kill_loses_no_finished_episode(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "killed"
    exe = Path(sys.executable).with_name("lerobot-fire-run")
    args = [
        str(exe),
        "--demos.num_episodes=2",
        "--policy.actor_hidden_dims=[32,32]",
        "--policy.discriminator_hidden_dims=[32,32]",
        "--loop.warmup_policy_pairs=40",
        "--trainer.updates_per_episode=5",
        "--budget.env_steps=null",
        "--budget.episodes=200",
        "--eval_episodes=0",
        f"--output_dir={out}",
    ]
    proc = subprocess.Popen(
        args,
        env={**os.environ, "HF_HUB_OFFLINE": "1"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    while time.time() < deadline:
        if (out / "metrics.jsonl").exists() and len(
            (out / "metrics.jsonl").read_text().splitlines()
        ) >= 3:
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    journaled = len(list((out / "journal").glob("episode_*.npz")))
    assert journaled >= 2 + 3
    cfg = tiny_config(out, episodes=len(metric_lines(out)) + 1, resume=True)
    cfg.policy = PolicyArgs(actor_hidden_dims=[32, 32], discriminator_hidden_dims=[32, 32])
    run(cfg, progress=False)
    ds = LeRobotDataset("local/fire_pushing_xy_session", root=out / "dataset")
    assert ds.num_episodes >= journaled  # every finished episode survived, then one more was added


def test_demonstrations_from_an_existing_dataset(tmp_path):
    from lerobot_fire.cli.collect import CollectConfig, collect
    from lerobot_fire.cli.common import DatasetArgs, TaskEnvArgs

    def demos(task, name):
        collect(
            CollectConfig(
                env=TaskEnvArgs(task=task),
                dataset=DatasetArgs(repo_id=f"local/{name}", root=str(tmp_path / name)),
                num_episodes=2,
                seed=5,
                output_dir=str(tmp_path / f"{name}_run"),
            ),
            progress=False,
        )

    demos("PushingXY-v0", "push")
    cfg = tiny_config(tmp_path / "run", episodes=1)
    cfg.demos = DemoArgs(repo_id="local/push", root=str(tmp_path / "push"))
    summary = run(cfg, progress=False)
    collected = json.loads((tmp_path / "push_run" / "collect.json").read_text())
    assert summary["demo_samples"] == collected["frames"]

    demos("PickAndPlaceXY-v0", "pnp")
    wrong = tiny_config(tmp_path / "wrong", episodes=1)
    wrong.demos = DemoArgs(repo_id="local/pnp", root=str(tmp_path / "pnp"))
    with pytest.raises(ValueError, match="does not match PushingXY-v0"):
        run(wrong, progress=False)
    missing = tiny_config(tmp_path / "missing", episodes=1)
    missing.demos = DemoArgs(repo_id="local/nothing", root=str(tmp_path / "nothing"))
    with pytest.raises(FileNotFoundError, match="--demos.repo_id"):
        run(missing, progress=False)


def test_loop_normalization_matches_lerobot_processors():
    from lerobot_fire.policies.fire.processor_fire import make_fire_pre_post_processors

    env = gym.make("lerobot_fire/PushingXY-v0")
    from lerobot_fire.experts import make_expert

    frames, _ = frames_from_expert_episode(env, make_expert(env, ExpertConfig(noise=1.0), 3), 3)
    env.close()
    stats = frame_stats(frames)
    cfg = PolicyArgs().fire_config("PushingXY-v0")
    norm = Normalization(cfg, stats)
    torch_stats = {
        k: {s: torch.as_tensor(v, dtype=torch.float32) for s, v in d.items()}
        for k, d in stats.items()
    }
    pre, post = make_fire_pre_post_processors(cfg, dataset_stats=torch_stats)
    f = frames[len(frames) // 2]
    batch = pre(
        {
            "observation.state": torch.as_tensor(f.observation["agent_pos"], dtype=torch.float32),
            "observation.environment_state": torch.as_tensor(
                f.observation["environment_state"], dtype=torch.float32
            ),
            "action": torch.as_tensor(f.action),
        }
    )
    ours = norm.state(f.observation)
    theirs = torch.cat([batch["observation.state"], batch["observation.environment_state"]], -1)[
        0
    ].numpy()
    # float64 here, float32 in LeRobot: a nearly constant feature (the goal cube) has a tiny std,
    # which magnifies float32 rounding to ~2e-5 in normalized units.
    np.testing.assert_allclose(ours, theirs, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(
        norm.action(f.action), batch["action"][0].numpy(), rtol=1e-5, atol=1e-5
    )
    a_n = np.array([[0.3, -0.7]], dtype=np.float32)
    np.testing.assert_allclose(
        norm.unnormalize_action(a_n), post(torch.as_tensor(a_n)).numpy(), rtol=1e-5, atol=1e-5
    )
