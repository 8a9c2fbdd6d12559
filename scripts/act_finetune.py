"""FIRE around an ACT policy on PushingXY, against plain BC fine-tuning on as much expert data.

End to end, each step with the project's or LeRobot's own commands:

1. ``lerobot-fire-collect``: the 50 noisy demonstrations of configs/pushing_xy.yaml (seed 0).
2. ``lerobot-train --policy.type=act``: a small ACT on them (CPU, one thread).
3. Held-out success of that checkpoint ("before"): 100 episodes, the FIRE run's evaluation seeds.
4. ``lerobot-fire-run --policy.path=<ACT>``: a FIRE session around it (simulated human),
   its expert data = the same 50 demos + corrections + last pairs; the final checkpoint is
   evaluated the same way ("after").
5. BC on equal data: the same ACT checkpoint fine-tuned on the 50 demos plus as many extra
   expert pairs as FIRE took, all from full scripted demonstrations (``collect_equal_data``:
   the next seeds after the demos, the last episode cut), two ways: FIRE's re-clone procedure
   (warm start, early stopping on held-out episodes), and as many updates at FIRE's
   per-episode learning rate and batch size as FIRE gave its policy, in the same per-episode
   blocks, guarded the same way (``--finetune.guard_updates``); evaluated the same way.

Writes ``<out>/result.json``; ``--reuse`` keeps the demos, the ACT and the FIRE run of an
earlier call. Example (10 minutes here on a quiet 2-core machine; 47 at load ~10, of which
lerobot-train 27 and the FIRE session 16)::

    nice -n 5 .venv/bin/python scripts/act_finetune.py --out=outputs/act_finetune
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

BIN = Path(sys.executable).parent
ACT = {  # small enough for a CPU (~200k parameters); no VAE, no dropout: fits best here
    "chunk_size": 10,
    "n_action_steps": 2,
    "dim_model": 64,
    "n_heads": 4,
    "dim_feedforward": 256,
    "n_encoder_layers": 2,
    "n_decoder_layers": 1,
    "use_vae": False,
    "dropout": 0.0,
    "optimizer_lr": 1e-3,
    "optimizer_weight_decay": 0.0,
}


def sh(args: list[str], log: Path) -> float:
    """Run a console command (one thread, offline), its output to ``log``; returns wall seconds."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    started = time.time()
    with log.open("w") as f:
        f.write(" ".join(args) + "\n")
        f.flush()
        code = subprocess.run(args, stdout=f, stderr=subprocess.STDOUT, env=env).returncode
    if code != 0:
        raise SystemExit(f"{args[0]} failed (exit {code}); see {log}")
    return round(time.time() - started, 1)


def evaluate(path: Path, episodes: int, seed: int) -> dict:
    """Held-out success of a LeRobot checkpoint: whole episodes, no interventions."""
    import gymnasium as gym

    from lerobot_fire.envs import gym_id
    from lerobot_fire.evaluation.rollouts import success_rate
    from lerobot_fire.loop.actors import LeRobotActor
    from lerobot_fire.seeds import EVAL, episode_seeds

    started = time.time()
    actor = LeRobotActor.from_pretrained(str(path), "PushingXY-v0")
    env = gym.make(gym_id("PushingXY-v0"), **actor.env_kwargs)
    seeds = episode_seeds(EVAL, seed, episodes)
    rate, outcomes = success_rate(env, actor.env_policy(env), seeds, progress=False)
    env.close()
    return {
        "checkpoint": str(path),
        "episodes": episodes,
        "first_seed": seeds[0],
        "success_rate": rate,
        "successes": int(sum(outcomes)),
        "eval_s": round(time.time() - started, 1),
    }


def bc_finetune(
    start: Path,
    target: int,
    updates: int,
    seed: int,
    finetune,
    out: Path,
    repo_id: str,
    demos: Path,
) -> dict:
    """The ACT checkpoint fine-tuned on ``target`` expert pairs of full noisy demonstrations.

    Two ways, both from the same checkpoint: ``reclone``, FIRE's re-clone procedure (warm
    start, early stopping on held-out episodes); ``updates``, as many updates at FIRE's
    per-episode learning rate and batch size as FIRE gave its policy (episodes x T).
    """
    import gymnasium as gym
    import numpy as np
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_fire.baselines.bc_equal_data import collect_equal_data
    from lerobot_fire.envs import gym_id
    from lerobot_fire.experts import ExpertConfig
    from lerobot_fire.loop.actors import LeRobotActor
    from lerobot_fire.loop.buffers import EpisodeBuffer
    from lerobot_fire.loop.finetune import PolicyFinetuner

    env = gym.make(gym_id("PushingXY-v0"))
    episodes, acc = collect_equal_data(env, target, seed, ExpertConfig(noise=1.0))
    env.close()
    # Its first episodes are the demonstrations ACT was trained on (same seeds, same expert).
    demo_actions = np.stack(
        LeRobotDataset(repo_id, root=demos).hf_dataset.with_format("numpy")["action"]
    )
    ours = np.stack([f.action for ep in episodes for f in ep][: len(demo_actions)])
    if not np.array_equal(ours, demo_actions):
        raise SystemExit("the equal-data collection does not start with the ACT's demonstrations")
    result = {"accounting": {k: v for k, v in asdict(acc).items() if k != "seeds"}}
    for how in ("reclone", "updates"):
        started = time.time()
        actor = LeRobotActor.from_pretrained(str(start), "PushingXY-v0")
        buffer = EpisodeBuffer(actor.observation_keys, 2)
        for frames in episodes:
            buffer.add_expert_runs(frames)
        torch.manual_seed(seed)
        tuner = PolicyFinetuner(
            actor.policy, actor.preprocessor, buffer, finetune, actor.instruction, seed=seed
        )
        if how == "reclone":
            info = tuner.clone()
        else:
            # In blocks of FIRE's per-episode size, each guarded as FIRE's are.
            block = finetune.updates_per_episode or updates
            kept = [
                tuner.update(min(block, updates - done)).get("policy_update_kept", 1)
                for done in range(0, updates, block)
            ]
            info = {"updates": updates, "lr": tuner.update_lr, "blocks_kept": sum(kept)}
        path = actor.save_pretrained(out / how / "pretrained_model")
        result[how] = {
            "checkpoint": str(path),
            "training": info,
            "wall_s": round(time.time() - started, 1),
        }
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="outputs/act_finetune")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--demos", type=int, default=50)
    p.add_argument("--train_steps", type=int, default=3000)
    p.add_argument("--train_batch_size", type=int, default=24)
    p.add_argument("--env_steps", type=int, default=10_000, help="FIRE session budget")
    p.add_argument("--warmup_policy_pairs", type=int, default=2000)
    p.add_argument("--eval_episodes", type=int, default=100)
    p.add_argument("--finetune_batch_size", type=int, default=64)
    p.add_argument("--finetune_updates_per_episode", type=int, default=10)
    p.add_argument("--clone_max_epochs", type=int, default=5)
    p.add_argument("--clone_patience", type=int, default=2)
    p.add_argument("--reuse", action="store_true", help="keep finished steps of an earlier run")
    args = p.parse_args()

    import torch

    torch.set_num_threads(1)
    from lerobot_fire.loop.finetune import FinetuneConfig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    started = time.time()
    result: dict = {"command": " ".join([sys.executable, *sys.argv]), "args": vars(args)}
    repo_id, demos = f"local/act_finetune_demos_seed{args.seed}", out / "demos"
    times: dict = {}

    # 1. demonstrations (configs/pushing_xy.yaml: 50 episodes, expert noise 1)
    # Steps 1, 2 and 4 are skipped when their output exists (--reuse): a rerun redoes the rest.
    def done(path: Path, step: str) -> bool:
        if args.reuse and path.exists():
            times[step] = "reused"
            return True
        return False

    if not done(out / "collect" / "collect.json", "collect"):
        times["collect"] = sh(
            [
                str(BIN / "lerobot-fire-collect"),
                "--env.task=PushingXY-v0",
                f"--num_episodes={args.demos}",
                f"--seed={args.seed}",
                "--expert.noise=1",
                f"--dataset.repo_id={repo_id}",
                f"--dataset.root={demos}",
                f"--output_dir={out / 'collect'}",
            ],
            logs / "collect.log",
        )
    demo_frames = json.loads((out / "collect" / "collect.json").read_text())["frames"]

    # 2. ACT by lerobot-train
    train_dir = out / "train"
    if not done(train_dir / "checkpoints" / "last" / "pretrained_model", "train"):
        times["train"] = sh(
            [
                str(BIN / "lerobot-train"),
                "--policy.type=act",
                f"--dataset.repo_id={repo_id}",
                f"--dataset.root={demos}",
                *[
                    f"--policy.{k}={str(v).lower() if isinstance(v, bool) else v}"
                    for k, v in ACT.items()
                ],
                "--policy.pretrained_backbone_weights=null",
                "--policy.device=cpu",
                "--policy.push_to_hub=false",
                f"--steps={args.train_steps}",
                f"--batch_size={args.train_batch_size}",
                "--wandb.enable=false",
                "--env_eval_freq=0",
                "--num_workers=0",
                f"--save_freq={args.train_steps}",
                "--log_freq=500",
                f"--seed={args.seed}",
                f"--output_dir={train_dir}",
            ],
            logs / "train.log",
        )
    start = train_dir / "checkpoints" / "last" / "pretrained_model"
    result["act"] = {"checkpoint": str(start), "config": ACT, "steps": args.train_steps}

    # 3. before
    result["before"] = evaluate(start, args.eval_episodes, args.seed)
    print("before", result["before"], flush=True)

    # 4. FIRE around it
    finetune = FinetuneConfig(
        batch_size=args.finetune_batch_size,
        updates_per_episode=args.finetune_updates_per_episode,
        clone_max_epochs=args.clone_max_epochs,
        clone_patience=args.clone_patience,
    )
    fire_dir = out / "fire"
    if not done(fire_dir / "summary.json", "fire"):
        times["fire"] = sh(
            [
                str(BIN / "lerobot-fire-run"),
                "--config_path=configs/pushing_xy.yaml",
                f"--policy.path={start}",
                f"--demos.repo_id={repo_id}",
                f"--demos.root={demos}",
                f"--budget.env_steps={args.env_steps}",
                f"--loop.warmup_policy_pairs={args.warmup_policy_pairs}",
                f"--finetune.batch_size={finetune.batch_size}",
                f"--finetune.updates_per_episode={finetune.updates_per_episode}",
                f"--finetune.clone_max_epochs={finetune.clone_max_epochs}",
                f"--finetune.clone_patience={finetune.clone_patience}",
                "--eval_episodes=0",
                f"--seed={args.seed}",
                f"--output_dir={fire_dir}",
            ],
            logs / "fire.log",
        )
    summary = json.loads((fire_dir / "summary.json").read_text())
    if summary["demo_samples"] != demo_frames:
        raise SystemExit(
            f"FIRE started from {summary['demo_samples']} demo pairs, not {demo_frames}"
        )
    result["fire"] = {
        k: summary[k]
        for k in (
            "episodes",
            "env_steps",
            "demo_samples",
            "expert_samples",
            "correction_steps",
            "queries",
            "true_positives",
            "false_positives",
            "false_negatives",
            "discriminator_updates",
            "reclones",
            "successes",
            "human",
            "final_beta",
            "final_checkpoint",
        )
        if k in summary
    }
    result["after"] = evaluate(Path(summary["final_checkpoint"]), args.eval_episodes, args.seed)
    print("after", result["after"], flush=True)

    # 5. BC fine-tuning on as much expert data, all from full demonstrations
    target = summary["demo_samples"] + summary["expert_samples"]
    updates = summary["episodes"] * finetune.updates_per_episode
    result["fire"]["policy_updates"] = updates
    result["fire"]["reclone_epochs"] = [
        row["clone_epochs"]
        for row in map(json.loads, (fire_dir / "metrics.jsonl").read_text().splitlines())
        if "clone_epochs" in row
    ]
    bc = bc_finetune(
        start, target, updates, args.seed, finetune, out / "bc_equal_data", repo_id, demos
    )
    for how in ("reclone", "updates"):
        times[f"bc_{how}"] = bc[how]["wall_s"]
        bc[how]["eval"] = evaluate(Path(bc[how]["checkpoint"]), args.eval_episodes, args.seed)
        print("bc", how, bc[how]["eval"], flush=True)
    result["bc_equal_data"] = bc

    result["expert_samples"] = {
        "demonstrations": summary["demo_samples"],
        "fire_in_loop": summary["expert_samples"],
        "bc_extra": bc["accounting"]["samples"] - summary["demo_samples"],
    }
    times["total"] = round(time.time() - started, 1)
    result["times_s"] = times
    (out / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: result[k] for k in ("before", "after", "expert_samples")}, indent=2))
    rates = {how: f"{bc[how]['eval']['success_rate']:.0%}" for how in ("reclone", "updates")}
    print(f"BC on equal data: {rates}; written {out / 'result.json'}")


if __name__ == "__main__":
    main()
