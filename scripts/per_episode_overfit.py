"""Does the loop's per-episode BC update overfit the expert data? A measurement without the loop.

FIRE's initial clone (``FireTrainer.clone`` on the task's noisy demonstrations, exactly as a
session makes it) is then given the per-episode policy updates alone, on the same demos, with
nothing new coming in: ``--updates`` is a list of cumulative numbers of BC steps (batch 256,
lr 1e-4; a 30,000-step PushingXY run makes about 900 episodes x 70 steps of them). After each
the policy is evaluated on the run's 100 held-out episodes. ``--guard=true`` uses the guarded
updates (``TrainerConfig.guard_policy_updates``), ``false`` the paper's plain ones.

    .venv/bin/python scripts/per_episode_overfit.py --task=PushingXY-v0 --seed=0 --guard=false
    .venv/bin/python scripts/per_episode_overfit.py --task=PushingXY-v0 --seed=0 --guard=true

Writes one JSON line per point to stdout and to ``--out`` (default
``outputs/per_episode_overfit/<task>_seed<seed>_guard<guard>.jsonl``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from lerobot_fire.baselines.dac.training import PAPER_DEMO_EPISODES
from lerobot_fire.envs import gym_id, task_spec
from lerobot_fire.evaluation.rollouts import success_rate
from lerobot_fire.experts import ExpertConfig
from lerobot_fire.loop.buffers import PairBuffer
from lerobot_fire.loop.normalization import Normalization
from lerobot_fire.loop.session import (
    PolicyArgs,
    add_expert_episodes,
    expert_demonstrations,
    frame_stats,
)
from lerobot_fire.loop.trainer import FireTrainer, TrainerConfig
from lerobot_fire.policies.fire.modeling_fire import FirePolicy
from lerobot_fire.seeds import EVAL, episode_seeds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="PushingXY-v0")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--guard", choices=["true", "false"], default="false")
    parser.add_argument("--updates", default="0,2000,5000,10000,20000")
    parser.add_argument("--eval_episodes", type=int, default=100)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    task = task_spec(args.task).name
    checkpoints = sorted(int(x) for x in args.updates.split(","))
    out = Path(
        args.out or f"outputs/per_episode_overfit/{task}_seed{args.seed}_guard{args.guard}.jsonl"
    )
    out.parent.mkdir(parents=True, exist_ok=True)

    env = gym.make(gym_id(task))
    episodes, _ = expert_demonstrations(env, ExpertConfig(), args.seed, PAPER_DEMO_EPISODES[task])
    frames = [f for ep in episodes for f in ep]
    policy_cfg = PolicyArgs().fire_config(task)
    norm = Normalization(policy_cfg, frame_stats(frames))
    torch.manual_seed(args.seed)
    policy = FirePolicy(policy_cfg)
    policy.eval()
    trainer_cfg = TrainerConfig(guard_policy_updates=args.guard == "true")
    pairs = PairBuffer(policy_cfg.state_dim, policy_cfg.action_dim)
    add_expert_episodes(pairs, episodes, norm, trainer_cfg.clone_validation_fraction)
    trainer = FireTrainer(policy, trainer_cfg, seed=args.seed)
    clone = trainer.clone(pairs)

    @torch.no_grad()
    def act(obs):
        a = policy.actor_action(torch.from_numpy(norm.state(obs)).unsqueeze(0))[0]
        return np.clip(norm.unnormalize_action(a), -1.0, 1.0)

    seeds = episode_seeds(EVAL, args.seed, args.eval_episodes)
    done, kept = 0, 0
    horizon = env.spec.max_episode_steps
    with out.open("w") as f:
        for target in checkpoints:
            while done < target:  # in per-episode chunks of T = horizon steps
                steps = min(horizon, target - done)
                kept += trainer.update_policy(pairs, steps).get("policy_update_kept", 1)
                done += steps
            rate, _ = success_rate(env, act, seeds, progress=False)
            row = {
                "task": task,
                "seed": args.seed,
                "guard": args.guard == "true",
                "demos": len(episodes),
                "demo_pairs": len(pairs),
                "clone_epochs": clone["clone_epochs"],
                "updates": done,
                "updates_kept": kept * horizon if args.guard == "true" else done,
                "success": rate,
            }
            print(json.dumps(row), flush=True)
            f.write(json.dumps(row) + "\n")
    env.close()


if __name__ == "__main__":
    main()
