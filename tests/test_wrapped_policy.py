"""FIRE around a LeRobot policy (``lerobot-fire-run --policy.path=``), with a chunked ACT.

The pitfall these guard: ACT's ``select_action`` pops from an internal action queue, and
the simulated human's look-ahead calls the policy on imagined futures. A look-ahead that
touched the queue would change the real episode it looked into.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from lerobot_fire.experts import ExpertConfig, make_expert
from lerobot_fire.loop.session import frame_stats, frames_from_expert_episode

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
TINY_ACT = {
    "chunk_size": 10,
    "n_action_steps": 4,
    "dim_model": 32,
    "n_heads": 2,
    "dim_feedforward": 64,
    "n_encoder_layers": 1,
    "n_decoder_layers": 1,
    "n_vae_encoder_layers": 1,
    "latent_dim": 4,
}


@pytest.fixture(autouse=True)
def offline(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    torch.set_num_threads(1)


def tiny_act_checkpoint(directory: Path, seed: int = 0) -> Path:
    """An untrained tiny ACT for PushingXY with its processors, saved as lerobot-train saves it."""
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    env = gym.make("lerobot_fire/PushingXY-v0")
    frames, _ = frames_from_expert_episode(env, make_expert(env, ExpertConfig(noise=0.5), 0), 0)
    env.close()
    stats = {
        k: {s: torch.as_tensor(v, dtype=torch.float32) for s, v in d.items()}
        for k, d in frame_stats(frames).items()
    }
    cfg = ACTConfig(
        device="cpu",
        pretrained_backbone_weights=None,
        input_features={
            "observation.state": PolicyFeature(FeatureType.STATE, (2,)),
            "observation.environment_state": PolicyFeature(FeatureType.ENV, (6,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
        **TINY_ACT,
    )
    torch.manual_seed(seed)
    policy = ACTPolicy(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    for part in (policy, pre, post):
        part.save_pretrained(directory)
    return directory


@pytest.fixture(scope="module")
def act_path(tmp_path_factory) -> Path:
    return tiny_act_checkpoint(tmp_path_factory.mktemp("act") / "pretrained_model")


def test_episode_buffer_batches_match_lerobot_dataset(tmp_path):
    """Chunks, padding and keys as LeRobotDataset gives them with ACT's delta_timestamps."""
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.act.configuration_act import ACTConfig

    from lerobot_fire.data import EpisodeRecorder
    from lerobot_fire.loop.buffers import EpisodeBuffer

    env = gym.make("lerobot_fire/PushingXY-v0")
    expert = make_expert(env, ExpertConfig(noise=1.0), 0)
    episodes = [frames_from_expert_episode(env, expert, seed)[0] for seed in (0, 1)]
    env.close()
    episodes.append(episodes[0][:3])  # shorter than a chunk
    buffer = EpisodeBuffer(["agent_pos", "environment_state"], 2)
    with EpisodeRecorder.create("PushingXY-v0", "local/chunks", tmp_path / "ds") as rec:
        for frames in episodes:
            for f in frames:
                rec.add_step(f.observation, f.action, f.reward, f.done, f.success)
            rec.end_episode()
            buffer.add_expert_runs(frames)
    cfg = ACTConfig(
        chunk_size=7,
        n_action_steps=7,
        input_features={"observation.environment_state": PolicyFeature(FeatureType.ENV, (6,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
    )
    ds = LeRobotDataset("local/chunks", root=tmp_path / "ds")
    ds = LeRobotDataset(
        "local/chunks",
        root=tmp_path / "ds",
        delta_timestamps=resolve_delta_timestamps(cfg, ds.meta),
    )
    assert len(ds) == len(buffer) and buffer.num_episodes == 3
    idx = np.array([0, 5, len(episodes[0]) - 2, len(episodes[0]), len(ds) - 1, len(ds) - 3])
    ours = buffer.batch(idx, cfg.observation_delta_indices, cfg.action_delta_indices)
    for i, k in enumerate(idx):
        item = ds[int(k)]
        for key in (
            "observation.state",
            "observation.environment_state",
            "action",
            "action_is_pad",
        ):
            assert torch.equal(ours[key][i], item[key]), (key, k)
    assert ours["action_is_pad"][-1].sum() == 7 - 3  # 3 frames left in the short episode


def _run_real(actor, env, seed, steps, lookahead=None):
    obs, _ = env.reset(seed=seed)
    actor.reset()
    actions = []
    for _ in range(steps):
        action = actor.act(obs)
        if lookahead is not None:
            lookahead(obs, action)
        actions.append(action)
        obs, *_ = env.step(action)
    return np.stack(actions)


def _imagined(actor, env, obs, steps, fresh=False):
    """Two look-ahead rollouts from one context, as the simulated human runs them."""
    base = env.unwrapped
    rollouts = []
    with actor.imagine(env, fresh=fresh) as policy_action:
        for _ in range(2):
            snap = base.snapshot()
            o, seq = obs, []
            for _ in range(steps):
                a = policy_action(o)
                seq.append(a)
                o, *_ = base.step(a)
            base.restore(snap)
            base.release(snap)
            rollouts.append(np.stack(seq))
    return rollouts


def test_lookahead_has_no_side_effects_on_the_action_queue(act_path):
    from lerobot_fire.loop.actors import LeRobotActor

    actor = LeRobotActor.from_pretrained(str(act_path), "PushingXY-v0")
    env = gym.make("lerobot_fire/PushingXY-v0")
    plain = _run_real(actor, env, seed=7, steps=25)
    checked = {"n": 0}

    def look(obs, action):
        rng = torch.get_rng_state()
        queue = [a.clone() for a in actor.policy._action_queue]
        a, b = _imagined(actor, env, obs, steps=9)
        # Each rollout starts where the real policy goes on from (this step's action first)
        # and the two agree: no rollout leaks into the next.
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a[0], action)
        f1, f2 = _imagined(actor, env, obs, steps=3, fresh=True)  # a new plan (hand-back)
        np.testing.assert_array_equal(f1, f2)
        assert [q.tolist() for q in actor.policy._action_queue] == [q.tolist() for q in queue]
        assert torch.equal(torch.get_rng_state(), rng)
        checked["n"] += 1

    with_lookahead = _run_real(actor, env, seed=7, steps=25, lookahead=look)
    np.testing.assert_array_equal(plain, with_lookahead)
    assert checked["n"] == 25

    def naive(obs, action):  # calling the policy directly would eat the real queue
        actor._select(obs)

    assert not np.array_equal(plain, _run_real(actor, env, seed=7, steps=25, lookahead=naive))
    env.close()


class RecordingEnv(gym.Wrapper):
    """Records the actions the loop executes (look-ahead steps the bare env, not this wrapper)."""

    def __init__(self, env):
        super().__init__(env)
        self.executed = []

    def step(self, action):
        self.executed.append(np.array(action, copy=True))
        return self.env.step(action)


def test_discriminator_scores_the_executed_action(act_path):
    from lerobot_fire.humans import SimulatedHuman, SimulatedHumanConfig
    from lerobot_fire.loop.actors import LeRobotActor
    from lerobot_fire.loop.algorithm import FireLoop, LoopConfig
    from lerobot_fire.loop.buffers import EpisodeBuffer, PairBuffer
    from lerobot_fire.loop.finetune import FinetuneConfig, PolicyFinetuner
    from lerobot_fire.loop.normalization import Normalization
    from lerobot_fire.loop.session import PolicyArgs
    from lerobot_fire.loop.trainer import FireTrainer, TrainerConfig
    from lerobot_fire.policies.fire.modeling_fire import FirePolicy

    env = RecordingEnv(gym.make("lerobot_fire/PushingXY-v0"))
    demos, _ = frames_from_expert_episode(env, make_expert(env, ExpertConfig(noise=0.0), 0), 0)
    # threshold ~1, beta 1: a query at every autonomous step, each answered by look-ahead.
    pcfg = PolicyArgs(
        actor_hidden_dims=[8], discriminator_hidden_dims=[16], threshold=0.999, beta=1, delta_fp=0
    ).fire_config("PushingXY-v0")
    critic, norm = FirePolicy(pcfg), Normalization(pcfg, frame_stats(demos))
    actor = LeRobotActor.from_pretrained(str(act_path), "PushingXY-v0")
    finetuner = PolicyFinetuner(
        actor.policy, actor.preprocessor, EpisodeBuffer(actor.observation_keys, 2), FinetuneConfig()
    )
    human = SimulatedHuman(
        env, SimulatedHumanConfig(notice_every=1, min_correction_steps=2, max_correction_steps=6)
    )
    loop = FireLoop(
        env,
        critic,
        norm,
        FireTrainer(critic, TrainerConfig()),
        human,
        LoopConfig(warmup_policy_pairs=0),
        PairBuffer(8, 2),
        PairBuffer(8, 2),
        actor=actor,
        finetuner=finetuner,
    )
    loop.counters.discriminator_updates = 1  # warmed up: D feeds the predictor
    env.executed.clear()
    result = loop.run_episode(seed=3)
    frames = result.frames
    assert result.queries > 0 and result.correction_steps > 0 and human.stats.lookahead_steps > 0
    np.testing.assert_array_equal(np.stack(env.executed), np.stack([f.action for f in frames]))
    # D of each policy step is D of the action that ran.
    for f in frames:
        if not f.intervention:
            d = loop._score(norm.state(f.observation), norm.action(f.action))
            assert f.discriminator_score == pytest.approx(d, abs=1e-7)
    # And that action is what the policy alone gives, replayed with its queue reset only at
    # the start and after each hand-back: the look-aheads changed nothing.
    replay = LeRobotActor.from_pretrained(str(act_path), "PushingXY-v0")
    replay.reset()
    for prev, f in zip([None, *frames[:-1]], frames, strict=True):
        if f.intervention:
            continue
        if prev is not None and prev.intervention:
            replay.reset()
        np.testing.assert_array_equal(replay.act(f.observation), f.action)
    # Expert data for the wrapped policy: one episode per run of expert frames.
    runs = sum(f.expert and (i == 0 or not frames[i - 1].expert) for i, f in enumerate(frames))
    assert finetuner.episodes.num_episodes == runs
    assert len(finetuner.episodes) == sum(f.expert for f in frames)
    env.close()


def test_finetuner_holds_out_fixed_episodes_and_undoes_harmful_updates(act_path):
    from lerobot_fire.loop.actors import LeRobotActor
    from lerobot_fire.loop.buffers import EpisodeBuffer
    from lerobot_fire.loop.finetune import FinetuneConfig, PolicyFinetuner

    actor = LeRobotActor.from_pretrained(str(act_path), "PushingXY-v0")
    env = gym.make("lerobot_fire/PushingXY-v0")
    buffer = EpisodeBuffer(actor.observation_keys, 2)
    expert = make_expert(env, ExpertConfig(noise=0.0), 0)
    for seed in range(5):  # episode 4 is held out
        frames, _ = frames_from_expert_episode(env, expert, seed)
        for f in frames:
            f.expert = True
        buffer.add_expert_runs(frames)
    env.close()
    train, val = buffer.split(0.2)
    starts, ends = buffer.episode_bounds()
    assert val.tolist() == list(range(starts[4], ends[4])) and len(train) == starts[4]
    tuner = PolicyFinetuner(
        actor.policy, actor.preprocessor, buffer, FinetuneConfig(batch_size=8, clone_lr=1.0)
    )
    weights = {k: v.clone() for k, v in actor.policy.state_dict().items()}
    # lr 0.1 on ACT overshoots: the held-out loss rises, and the update is undone.
    info = tuner.update(3)
    assert info["policy_update_kept"] == 0
    assert all(torch.equal(weights[k], v) for k, v in actor.policy.state_dict().items())
    unguarded = PolicyFinetuner(
        actor.policy,
        actor.preprocessor,
        buffer,
        FinetuneConfig(batch_size=8, clone_lr=1.0, guard_updates=False),
    )
    assert "policy_update_kept" not in unguarded.update(3)
    assert not all(torch.equal(weights[k], v) for k, v in actor.policy.state_dict().items())


def test_a_policy_for_another_task_is_refused_with_the_feature_named(act_path):
    from lerobot_fire.loop.actors import LeRobotActor

    with pytest.raises(ValueError, match=r"observation.state of shape \(2,\).*PickAndPlaceXY-v0"):
        LeRobotActor.from_pretrained(str(act_path), "PickAndPlaceXY-v0")
    with pytest.raises(FileNotFoundError, match="not a LeRobot policy"):
        LeRobotActor.from_pretrained(str(act_path.parent / "nothing"), "PushingXY-v0")


def _wrapped_config(out: Path, path: Path, episodes: int, **kwargs):
    from lerobot_fire.cli.run import DemoArgs, HumanArgs, RunConfig
    from lerobot_fire.humans import SimulatedHumanConfig
    from lerobot_fire.loop.algorithm import LoopConfig
    from lerobot_fire.loop.finetune import FinetuneConfig
    from lerobot_fire.loop.session import Budget, PolicyArgs
    from lerobot_fire.loop.trainer import TrainerConfig

    return RunConfig(
        demos=DemoArgs(num_episodes=2, expert=ExpertConfig(noise=0.5)),
        policy=PolicyArgs(path=str(path), discriminator_hidden_dims=[32, 32], beta=3),
        loop=LoopConfig(warmup_policy_pairs=20, reclone_every=5),
        trainer=TrainerConfig(batch_size=32, updates_per_episode=3),
        finetune=FinetuneConfig(batch_size=8, clone_max_epochs=2, clone_patience=1),
        # Few look-aheads (an untrained ACT fails, so each runs to the horizon): cheap test.
        human=HumanArgs(
            simulated=SimulatedHumanConfig(
                notice_every=15, min_correction_steps=4, max_correction_steps=4
            )
        ),
        budget=Budget(env_steps=None, episodes=episodes),
        checkpoint_fractions=[0.5],
        eval_episodes=0,
        output_dir=str(out),
        **kwargs,
    )


def test_wrapped_session_resumes_exactly(tmp_path, act_path):
    from lerobot_fire.cli.run import run

    def lines(out):
        rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
        for r in rows:
            r.pop("wall_s")
        return rows

    run(_wrapped_config(tmp_path / "straight", act_path, episodes=2), progress=False)
    run(_wrapped_config(tmp_path / "cut", act_path, episodes=1), progress=False)
    run(_wrapped_config(tmp_path / "cut", act_path, episodes=2, resume=True), progress=False)
    assert lines(tmp_path / "cut") == lines(tmp_path / "straight")
    assert any(r.get("clone_epochs") for r in lines(tmp_path / "straight"))
    a = tmp_path / "straight" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"
    b = tmp_path / "cut" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"
    assert a.read_bytes() == b.read_bytes()


def _cli(args: list[str], timeout: int = 300) -> None:
    result = subprocess.run(args, capture_output=True, text=True, env=ENV, timeout=timeout)
    assert result.returncode == 0, (
        f"{args[0]} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    )


def test_fire_fine_tunes_an_act_trained_with_lerobot_train(tmp_path):
    """lerobot-train ACT -> lerobot-fire-run --policy.path -> ACTPolicy.from_pretrained / make_policy."""
    import draccus
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from safetensors.torch import load_file

    from lerobot_fire.cli.collect import CollectConfig, collect
    from lerobot_fire.cli.common import DatasetArgs
    from lerobot_fire.cli.run import RunConfig, run
    from lerobot_fire.envs.configs import FireEnvConfig

    demos = tmp_path / "demos"
    collect(
        CollectConfig(
            dataset=DatasetArgs(repo_id="local/act_demos", root=str(demos)),
            expert=ExpertConfig(noise=0.5),
            num_episodes=3,
            seed=0,
            output_dir=str(tmp_path / "collect"),
        ),
        progress=False,
    )
    _cli(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=act",
            "--dataset.repo_id=local/act_demos",
            f"--dataset.root={demos}",
            *[f"--policy.{k}={v}" for k, v in TINY_ACT.items()],
            "--policy.pretrained_backbone_weights=null",
            "--policy.optimizer_lr=1e-4",
            "--steps=40",
            "--batch_size=8",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--wandb.enable=false",
            "--env_eval_freq=0",
            "--num_workers=0",
            "--save_freq=40",
            "--log_freq=40",
            "--seed=0",
            f"--output_dir={tmp_path / 'train'}",
        ]
    )
    start = tmp_path / "train" / "checkpoints" / "last" / "pretrained_model"
    run_dir = tmp_path / "fire"
    # lerobot-fire-run's own parsing (draccus, the same flags), in-process to save a start-up.
    cfg = draccus.parse(
        RunConfig,
        config_path="configs/pushing_xy.yaml",
        args=[
            f"--policy.path={start}",
            "--demos.repo_id=local/act_demos",
            f"--demos.root={demos}",
            "--policy.discriminator_hidden_dims=[32,32]",
            "--policy.beta=3",
            "--loop.warmup_policy_pairs=20",
            "--loop.reclone_every=5",
            "--trainer.batch_size=32",
            "--trainer.updates_per_episode=3",
            "--finetune.batch_size=8",
            "--finetune.clone_max_epochs=2",
            "--finetune.clone_patience=1",
            "--human.simulated.notice_every=15",
            "--human.simulated.min_correction_steps=4",
            "--human.simulated.max_correction_steps=4",
            "--budget.env_steps=null",
            "--budget.episodes=3",
            "--checkpoint_fractions=[0.5]",
            "--eval_episodes=1",
            f"--output_dir={run_dir}",
        ],
    )
    assert cfg.policy.path == str(start)
    run(cfg, progress=False)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["discriminator_updates"] >= 1 and summary["reclones"] >= 1
    assert (
        summary["demo_samples"]
        == json.loads((tmp_path / "collect" / "collect.json").read_text())["frames"]
    )
    assert 0.0 <= summary["eval"]["success_rate"] <= 1.0
    final = Path(summary["final_checkpoint"])
    assert final == run_dir / "checkpoints" / "last" / "pretrained_model"
    assert (run_dir / "checkpoints" / "last" / "discriminator" / "model.safetensors").exists()
    assert (run_dir / "checkpoints" / "000002" / "pretrained_model" / "config.json").exists()

    # A LeRobot ACT checkpoint, retrained: loads as before, weights moved.
    policy = ACTPolicy.from_pretrained(final)
    assert policy.config.chunk_size == TINY_ACT["chunk_size"]
    before, after = (
        load_file(str(start / "model.safetensors")),
        load_file(str(final / "model.safetensors")),
    )
    assert before.keys() == after.keys()
    assert any(not torch.equal(before[k], after[k]) for k in before)
    cfg = PreTrainedConfig.from_pretrained(final)
    cfg.pretrained_path = final
    policy = make_policy(cfg, env_cfg=FireEnvConfig(task="PushingXY-v0"))
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(final))
    obs = {
        "observation.state": torch.zeros(1, 2),
        "observation.environment_state": torch.zeros(1, 6),
    }
    action = post(policy.select_action(pre(obs)))
    assert action.shape == (1, 2)


def test_an_image_policy_gets_pixels_and_retrains_on_them(tmp_path):
    """observation.image (3, S, S) in the policy: the session's env renders S x S images."""
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_fire.cli.collect import CollectConfig, collect
    from lerobot_fire.cli.common import DatasetArgs, TaskEnvArgs
    from lerobot_fire.cli.run import run

    demos = tmp_path / "demos"
    collect(
        CollectConfig(
            env=TaskEnvArgs(obs_type="pixels_state", image_size=32),
            dataset=DatasetArgs(repo_id="local/pixel_demos", root=str(demos)),
            num_episodes=1,
            output_dir=str(tmp_path / "collect"),
        ),
        progress=False,
    )
    ds = LeRobotDataset("local/pixel_demos", root=demos)
    cfg = ACTConfig(
        device="cpu",
        pretrained_backbone_weights=None,
        input_features={
            "observation.state": PolicyFeature(FeatureType.STATE, (2,)),
            "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
        **TINY_ACT,
    )
    torch.manual_seed(0)
    path = tmp_path / "act" / "pretrained_model"
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    for part in (ACTPolicy(cfg), pre, post):
        part.save_pretrained(path)
    rc = _wrapped_config(tmp_path / "run", path, episodes=1)
    rc.demos.repo_id, rc.demos.root = "local/pixel_demos", str(demos)
    rc.loop.warmup_policy_pairs = 10**6  # no D, no look-ahead: one episode, one update
    rc.finetune.batch_size = 4
    rc.trainer.updates_per_episode = 1
    summary = run(rc, progress=False)
    (line,) = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert np.isfinite(line["bc_loss"])  # ACT's loss on a batch of stored pixel frames
    policy = ACTPolicy.from_pretrained(summary["final_checkpoint"])
    assert "observation.image" in policy.config.image_features
    assert any(
        not torch.equal(a, b)
        for a, b in zip(
            policy.state_dict().values(),
            ACTPolicy.from_pretrained(path).state_dict().values(),
            strict=True,
        )
    )
