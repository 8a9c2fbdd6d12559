"""BC on equal data: behavioural cloning on as many expert pairs as a FIRE run used, all demos.

The comparison of FIRE.md's first evaluation: FIRE reaches some number N of expert (s, a)
samples (initial demonstrations plus corrections and last pairs); this baseline gets the
same N, all from full demonstrations by the same noisy expert, and nothing else.

Collection rule (``rule``):

* Episodes are recorded exactly as a FIRE session records its demonstrations: the
  scripted expert (``ExpertConfig``, the run's imperfection) on seeds
  ``lerobot_fire.seeds.episode_seed(DEMO, seed, attempt)``, attempt = 0, 1, 2, ...; only successful episodes
  are kept (a failed attempt is discarded and counted). With the FIRE run's seed and expert
  config the first episodes are therefore *the same* demonstrations FIRE started from.
* ``"cut"`` (default): whole episodes until the total reaches N, then the last episode is
  cut to its first steps so the total is exactly N (its prefix is still expert data; only
  its final steps are missing).
* ``"whole"``: whole episodes until the total is >= N; the overshoot (< one episode) is
  reported.

The policy is cloned with ``FireTrainer.clone`` on all pairs (normalization stats from the
collected pairs, as a FIRE session computes them from its demonstrations), i.e. exactly
FIRE's initial clone on a larger demonstration set. ``accounting`` in the result says
what was collected.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from lerobot_fire.envs import gym_id, task_spec
from lerobot_fire.evaluation.rollouts import success_rate
from lerobot_fire.experts import ExpertConfig, make_expert
from lerobot_fire.loop.buffers import PairBuffer
from lerobot_fire.loop.normalization import Normalization
from lerobot_fire.loop.session import (
    PolicyArgs,
    add_expert_episodes,
    frame_stats,
    frames_from_expert_episode,
    save_lerobot_checkpoint,
)
from lerobot_fire.loop.trainer import FireTrainer, TrainerConfig
from lerobot_fire.policies.fire.modeling_fire import FirePolicy
from lerobot_fire.seeds import DEMO, EVAL, episode_seed, episode_seeds

RULES = ("cut", "whole")


@dataclass
class Accounting:
    """What was collected for a target of ``target_samples`` expert pairs."""

    rule: str
    target_samples: int
    samples: int = 0  # pairs used for BC
    episodes: int = 0  # episodes that contributed pairs (the cut one included)
    full_episodes: int = 0  # of those, used whole
    cut_episode_steps: int | None = None  # "cut": steps kept of the last episode (None: not cut)
    cut_episode_length: int | None = None  # "cut": that episode's full length
    attempts: int = 0  # expert episodes run
    failed_attempts: int = 0  # discarded (the expert failed)
    seeds: list[int] = field(default_factory=list)  # of the episodes used, in order
    overshoot: int = 0  # "whole": samples - target_samples


def collect_equal_data(
    env,
    target_samples: int,
    seed: int = 0,
    expert_config: ExpertConfig | None = None,
    rule: str = "cut",
    max_attempts: int = 10_000,
    progress: bool = False,
) -> tuple[list[list], Accounting]:
    """Full expert demonstrations until ``target_samples`` pairs (see the module docstring)."""
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}.")
    if target_samples < 1:
        raise ValueError(f"target_samples must be >= 1, got {target_samples}.")
    expert = make_expert(env, expert_config, seed)
    acc = Accounting(rule=rule, target_samples=int(target_samples))
    episodes: list[list] = []
    bar = tqdm(total=target_samples, desc="BC equal data", unit="pair", disable=not progress)
    while acc.samples < target_samples:
        if acc.attempts >= max_attempts:
            bar.close()
            raise RuntimeError(
                f"only {acc.samples} of {target_samples} expert pairs after {acc.attempts} attempts; "
                "the expert fails too often (lower its noise)."
            )
        env_seed = episode_seed(DEMO, seed, acc.attempts)
        frames, success = frames_from_expert_episode(env, expert, env_seed)
        acc.attempts += 1
        if not success:
            acc.failed_attempts += 1
            continue
        missing = target_samples - acc.samples
        if rule == "cut" and len(frames) > missing:
            acc.cut_episode_steps, acc.cut_episode_length = missing, len(frames)
            frames = frames[:missing]
        else:
            acc.full_episodes += 1
        episodes.append(frames)
        acc.seeds.append(env_seed)
        acc.episodes += 1
        acc.samples += len(frames)
        bar.update(len(frames))
    bar.close()
    acc.overshoot = acc.samples - target_samples
    return episodes, acc


def bc_on_equal_data(
    task: str,
    target_samples: int,
    seed: int = 0,
    expert_config: ExpertConfig | None = None,
    policy_args: PolicyArgs | None = None,
    trainer_config: TrainerConfig | None = None,
    rule: str = "cut",
    eval_episodes: int = 0,
    output_dir: Path | None = None,
    progress: bool = False,
) -> dict:
    """Collect, clone and (optionally) evaluate; returns a JSON-serializable summary.

    The policy and its stats are in ``summary["policy"]`` / ``summary["stats"]`` (not
    serialized; popped before writing ``result.json``). With ``output_dir`` the policy is
    saved in LeRobot format to ``<output_dir>/pretrained_model`` and the summary to
    ``<output_dir>/result.json``. The held-out evaluation uses the FIRE run's evaluation
    seeds (``episode_seeds(EVAL, seed, eval_episodes)``, the FIRE run's held-out set).
    """
    task = task_spec(task).name
    env = gym.make(gym_id(task))
    try:
        episodes, acc = collect_equal_data(
            env, target_samples, seed, expert_config, rule, progress=progress
        )
        frames = [f for ep in episodes for f in ep]
        stats = frame_stats(frames)
        policy_cfg = (policy_args or PolicyArgs()).fire_config(task)
        norm = Normalization(policy_cfg, stats)
        torch.manual_seed(seed)
        policy = FirePolicy(policy_cfg)
        policy.eval()
        pairs = PairBuffer(policy_cfg.state_dim, policy_cfg.action_dim, capacity=len(frames))
        trainer_config = trainer_config or TrainerConfig()
        add_expert_episodes(pairs, episodes, norm, trainer_config.clone_validation_fraction)
        clone = FireTrainer(policy, trainer_config, seed=seed).clone(pairs)
        summary: dict = {
            "task": task,
            "seed": seed,
            "accounting": asdict(acc),
            "clone": clone,
        }
        if eval_episodes > 0:

            @torch.no_grad()
            def act(obs):
                a = policy.actor_action(torch.from_numpy(norm.state(obs)).unsqueeze(0))[0]
                return np.clip(norm.unnormalize_action(a), -1.0, 1.0)

            seeds = episode_seeds(EVAL, seed, eval_episodes)
            rate, _ = success_rate(env, act, seeds, progress=progress, desc="BC eval")
            summary["eval"] = {"episodes": eval_episodes, "success_rate": rate}
    finally:
        env.close()
    if output_dir is not None:
        out = Path(output_dir)
        out.mkdir(parents=True, exist_ok=True)
        summary["checkpoint"] = str(
            save_lerobot_checkpoint(policy, stats, out / "pretrained_model")
        )
        (out / "result.json").write_text(json.dumps(summary, indent=2))
    summary["policy"], summary["stats"] = policy, stats
    return summary


# -- what a FIRE run reached -------------------------------------------------------------------
def run_expert_config(run_dir: Path) -> ExpertConfig:
    """The demonstrations' ExpertConfig of a FIRE run (from its run_config.json)."""
    cfg = json.loads((Path(run_dir) / "run_config.json").read_text())
    raw = dict(cfg["demos"]["expert"])
    for key in ("pace_range", "hesitation_steps"):
        if key in raw:
            raw[key] = tuple(raw[key])
    return ExpertConfig(**raw)


def run_demo_samples(run_dir: Path) -> int:
    """How many expert pairs the run's initial demonstrations had."""
    run_dir = Path(run_dir)
    summary = run_dir / "summary.json"
    if summary.exists():
        return int(json.loads(summary.read_text())["demo_samples"])
    state = torch.load(run_dir / "state" / "loop_state.pt", weights_only=False)
    return int(state["counters"]["demo_samples"])


def run_expert_sample_targets(run_dir: Path) -> list[dict]:
    """Per checkpoint of a FIRE run: its expert samples, demos included (the BC targets)."""
    run_dir = Path(run_dir)
    demos = run_demo_samples(run_dir)
    rows = []
    for meta_path in sorted((run_dir / "checkpoints").glob("*/checkpoint.json")):
        meta = json.loads(meta_path.read_text())
        rows.append(
            {
                "checkpoint": meta_path.parent.name,
                "budget_fraction": meta.get("budget_fraction"),
                "env_steps": meta.get("env_steps"),
                "expert_samples": int(meta["expert_samples"]) + demos,
            }
        )
    summary = run_dir / "summary.json"
    if summary.exists():
        s = json.loads(summary.read_text())
        rows.append(
            {
                "checkpoint": "last",
                "budget_fraction": 1.0,
                "env_steps": s.get("env_steps"),
                "expert_samples": int(s["expert_samples"]) + int(s["demo_samples"]),
            }
        )
    return rows


__all__ = [
    "Accounting",
    "bc_on_equal_data",
    "collect_equal_data",
    "run_expert_config",
    "run_expert_sample_targets",
]
