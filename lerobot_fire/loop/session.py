"""A FIRE session: demonstrations, initial clone, Algorithm 1 under a budget, checkpoints, resume.

Layout of ``outputs/<run>/``::

    run_config.json      the resolved configuration
    dataset/             the session LeRobotDataset (demos + every loop step)
    journal/             one npz per finished episode (crash recovery)
    state/               everything --resume needs (policy, buffers, optimizers, counters, RNG)
    checkpoints/NNNNNN/pretrained_model/   LeRobot-format policy snapshots (+ processors)
    checkpoints/NNNNNN/discriminator/      with --policy.path: D and beta (FirePolicy format)
    metrics.jsonl        one line per episode
    success_curves.png   success rate against expert samples and env steps
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from lerobot.configs import FeatureType, PolicyFeature
from tqdm.auto import tqdm

from lerobot_fire.data.demonstrations import run_expert_episode
from lerobot_fire.envs import gym_id, task_spec
from lerobot_fire.experts import ExpertConfig, make_expert
from lerobot_fire.humans.base import Human
from lerobot_fire.loop.actors import LeRobotActor
from lerobot_fire.loop.algorithm import Counters, FireLoop, Frame, LoopConfig
from lerobot_fire.loop.buffers import EpisodeBuffer, PairBuffer, is_validation_episode
from lerobot_fire.loop.finetune import FinetuneConfig, PolicyFinetuner
from lerobot_fire.loop.normalization import Normalization
from lerobot_fire.loop.recording import SessionRecorder, open_session_dataset
from lerobot_fire.loop.trainer import FireTrainer, TrainerConfig
from lerobot_fire.policies.fire.configuration_fire import FireConfig
from lerobot_fire.policies.fire.modeling_fire import FirePolicy
from lerobot_fire.policies.fire.processor_fire import make_fire_pre_post_processors
from lerobot_fire.seeds import DEMO, LOOP, episode_seed


@dataclass
class Budget:
    """The run stops when any set budget is spent."""

    env_steps: int | None = 30_000
    episodes: int | None = None
    expert_samples: int | None = None

    def __post_init__(self) -> None:
        if self.env_steps is None and self.episodes is None and self.expert_samples is None:
            raise ValueError(
                "set at least one budget: --budget.env_steps, --budget.episodes or --budget.expert_samples."
            )
        for name in ("env_steps", "episodes", "expert_samples"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"--budget.{name} must be >= 1 (or null), got {value}.")

    def spent(self, c: Counters) -> bool:
        return self.fraction(c) >= 1.0

    def fraction(self, c: Counters) -> float:
        parts = []
        if self.env_steps:
            parts.append(c.env_steps / self.env_steps)
        if self.episodes:
            parts.append(c.episodes / self.episodes)
        if self.expert_samples:
            parts.append(c.expert_samples / self.expert_samples)
        return max(parts)


@dataclass
class PolicyArgs:
    """The fire policy's settings for a session (FireConfig fields, paper defaults).

    With ``path`` (a LeRobot checkpoint's ``pretrained_model`` folder or a Hub repo id) that
    policy is the actor instead of the MLP; D and the predictor settings below still apply.
    """

    path: str | None = None  # wrap this LeRobot policy (act, diffusion, ...) as the actor
    device: str = "cpu"  # for the wrapped policy
    actor_hidden_dims: list[int] = field(default_factory=lambda: [256, 256])
    discriminator_hidden_dims: list[int] = field(default_factory=lambda: [256, 256])
    gradient_penalty_coef: float = 10.0
    threshold: float = 0.5
    beta: int = 20
    delta_fp: int = 1
    delta_fn: int = 3
    push_to_hub: bool = False  # upload the final fire policy (actor, D, beta) to repo_id
    repo_id: str | None = None

    def fire_config(self, task: str) -> FireConfig:
        spec = task_spec(task)
        skip = ("path", "device", "push_to_hub", "repo_id")
        fields = {k: v for k, v in asdict(self).items() if k not in skip}
        return FireConfig(
            device="cpu",
            input_features={
                "observation.state": PolicyFeature(FeatureType.STATE, (len(spec.agent_pos_names),)),
                "observation.environment_state": PolicyFeature(
                    FeatureType.ENV, (len(spec.environment_state_names),)
                ),
            },
            output_features={"action": PolicyFeature(FeatureType.ACTION, (spec.action_dim,))},
            push_to_hub=False,
            **fields,
        )


def add_expert_episodes(
    pairs: PairBuffer, episodes: list[list[Frame]], norm: Normalization, fraction: float
) -> None:
    """Whole expert episodes as normalized pairs; every ``is_validation_episode`` one held out."""
    for i, frames in enumerate(episodes):
        held_out = is_validation_episode(i, fraction)
        for f in frames:
            pairs.add(norm.state(f.observation), norm.action(f.action), held_out)


def frame_stats(frames: list[Frame]) -> dict[str, dict[str, np.ndarray]]:
    """Per-feature mean/std/min/max of the demonstrations (normalization for the whole run)."""
    out = {}
    for key, values in (
        ("observation.state", [f.observation["agent_pos"] for f in frames]),
        ("observation.environment_state", [f.observation["environment_state"] for f in frames]),
        ("action", [f.action for f in frames]),
    ):
        x = np.stack(values).astype(np.float64)
        out[key] = {
            "mean": x.mean(0),
            "std": x.std(0),
            "min": x.min(0),
            "max": x.max(0),
            "count": np.array([len(x)]),
        }
    return out


def _stats_to_json(stats: dict) -> dict:
    return {k: {s: np.asarray(v).tolist() for s, v in d.items()} for k, d in stats.items()}


def _stats_from_json(obj: dict) -> dict:
    return {k: {s: np.asarray(v) for s, v in d.items()} for k, d in obj.items()}


def save_lerobot_checkpoint(policy: FirePolicy, stats: dict, directory: Path) -> Path:
    """A folder that ``lerobot-eval --policy.path=`` and ``FirePolicy.from_pretrained`` load."""
    directory = Path(directory)
    policy.save_pretrained(directory)
    torch_stats = {
        k: {s: torch.as_tensor(v, dtype=torch.float32) for s, v in d.items()}
        for k, d in stats.items()
    }
    pre, post = make_fire_pre_post_processors(policy.config, dataset_stats=torch_stats)
    pre.save_pretrained(directory)
    post.save_pretrained(directory)
    return directory


def demo_frame(obs: dict, action, reward: float, done: bool, success: bool) -> Frame:
    """A demonstration frame: expert, not an intervention, not scored by D (-1)."""
    return Frame(
        obs,
        np.asarray(action, np.float32),
        float(reward),
        done,
        success,
        False,
        True,
        -1.0,
        False,
        0,
    )


def frames_from_expert_episode(env, expert, seed: int) -> tuple[list[Frame], bool]:
    frames: list[Frame] = []

    def record(obs, action, reward, done, success):
        frames.append(demo_frame(obs, action, reward, done, success))

    success, _ = run_expert_episode(env, expert, seed, on_step=record)
    return frames, success


def expert_demonstrations(
    env, expert_config: ExpertConfig, seed: int, num_episodes: int, progress: bool = False
) -> tuple[list[list[Frame]], int]:
    """A session's initial demonstrations: the first ``num_episodes`` successful expert episodes.

    Episode seeds are ``episode_seed(DEMO, seed, attempt)``; failed attempts are dropped.
    Returns the episodes and the number of attempts.
    """
    expert = make_expert(env, expert_config, seed)
    episodes, attempt = [], 0
    bar = tqdm(total=num_episodes, desc="demonstrations", unit="ep", disable=not progress)
    while len(episodes) < num_episodes:
        if attempt >= 3 * num_episodes:
            raise RuntimeError(
                "the expert failed too often to record the demonstrations; lower --demos.expert.noise."
            )
        frames, success = frames_from_expert_episode(env, expert, episode_seed(DEMO, seed, attempt))
        attempt += 1
        if success:
            episodes.append(frames)
            bar.update(1)
    bar.close()
    return episodes, attempt


class FireSession:
    """Wires env, human, policy, trainer, loop and recorder together for one run directory."""

    def __init__(self, cfg, make_human, progress: bool = True):
        self.cfg = cfg
        self.out = Path(cfg.output_dir)
        self.progress = progress
        self.task = task_spec(cfg.env.task).name
        self.actor: LeRobotActor | None = None
        self.finetuner: PolicyFinetuner | None = None
        if cfg.policy.path:
            self.actor = LeRobotActor.from_pretrained(
                cfg.policy.path, self.task, device=cfg.policy.device
            )
        self.env_kwargs = self.actor.env_kwargs if self.actor is not None else {}
        self.env = gym.make(gym_id(self.task), render_mode=cfg.env.render_mode, **self.env_kwargs)
        self._make_human = make_human
        self.metrics_path = self.out / "metrics.jsonl"
        self.state_dir = self.out / "state"

    # -- set-up ------------------------------------------------------------------------------
    def _initial_frames(self) -> list[list[Frame]]:
        """The initial demonstrations: from an existing dataset, or recorded from the expert."""
        cfg = self.cfg
        if cfg.demos.repo_id:
            return self._frames_from_dataset(cfg.demos.repo_id, cfg.demos.root)
        episodes, _ = expert_demonstrations(
            self.env, cfg.demos.expert, cfg.seed, cfg.demos.num_episodes, self.progress
        )
        return episodes

    def _frames_from_dataset(self, repo_id: str, root: str | None) -> list[list[Frame]]:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        try:
            ds = LeRobotDataset(repo_id, root=root)
        except Exception as err:
            raise FileNotFoundError(
                f"could not load the demonstrations dataset {repo_id!r} (root={root}): {err}. "
                "Check --demos.repo_id/--demos.root, or leave --demos.repo_id unset to record demos with the expert."
            ) from err
        spec = task_spec(self.task)
        want = {
            "observation.state": len(spec.agent_pos_names),
            "observation.environment_state": len(spec.environment_state_names),
            "action": spec.action_dim,
        }
        for key, dim in want.items():
            if key not in ds.features or tuple(ds.features[key]["shape"]) != (dim,):
                raise ValueError(
                    f"dataset {repo_id!r} does not match {self.task}: needs {key} of shape ({dim},), "
                    f"has {ds.features.get(key, {}).get('shape', 'nothing')}."
                )
        needs_pixels = "pixels" in self.env_kwargs.get("obs_type", "")
        if needs_pixels and ds.features.get("observation.image", {}).get("dtype") != "image":
            raise ValueError(
                f"the wrapped policy takes observation.image, but dataset {repo_id!r} has no "
                "observation.image stored as images (videos are not read here); record demos with "
                "lerobot-fire-collect --env.obs_type=pixels_state, or leave --demos.repo_id unset."
            )
        table = ds.hf_dataset.with_format("numpy")
        episodes: dict[int, list[Frame]] = {}
        for row in table:
            obs = {
                "agent_pos": row["observation.state"],
                "environment_state": row["observation.environment_state"],
            }
            if needs_pixels:
                obs["pixels"] = _hwc_uint8(row["observation.image"])
            done = bool(np.asarray(row.get("next.done", False)).reshape(-1)[0])
            success = bool(np.asarray(row.get("next.success", False)).reshape(-1)[0])
            reward = float(np.asarray(row.get("next.reward", 0.0)).reshape(-1)[0])
            frame = demo_frame(obs, row["action"], reward, done, success)
            episodes.setdefault(int(row["episode_index"]), []).append(frame)
        return [episodes[k] for k in sorted(episodes)]

    def _build(self, demos: list[list[Frame]] | None, stats: dict) -> None:
        cfg = self.cfg
        policy_cfg = cfg.policy.fire_config(self.task)
        self.stats = stats
        self.norm = Normalization(policy_cfg, stats)
        torch.manual_seed(cfg.seed)
        self.policy = FirePolicy(policy_cfg)
        self.policy.eval()
        state_dim, action_dim = policy_cfg.state_dim, policy_cfg.action_dim
        self.expert_pairs = PairBuffer(state_dim, action_dim)
        self.policy_pairs = PairBuffer(state_dim, action_dim)
        self.trainer = FireTrainer(self.policy, cfg.trainer, seed=cfg.seed)
        self.human: Human = self._make_human(self.env, cfg)
        self.loop = FireLoop(
            self.env,
            self.policy,
            self.norm,
            self.trainer,
            self.human,
            cfg.loop,
            self.expert_pairs,
            self.policy_pairs,
            **self._wrapped(policy_cfg),
        )
        if demos is not None:
            add_expert_episodes(
                self.expert_pairs, demos, self.norm, cfg.trainer.clone_validation_fraction
            )
            if self.finetuner is not None:
                for frames in demos:
                    self.finetuner.episodes.add_expert_runs(frames)
            self.loop.counters.demo_samples = len(self.expert_pairs)

    def _wrapped(self, policy_cfg: FireConfig) -> dict:
        """With --policy.path: the actor and its finetuner (D_E as episodes) for the loop."""
        if self.actor is None:
            return {}
        episodes = EpisodeBuffer(self.actor.observation_keys, policy_cfg.action_dim)
        self.finetuner = PolicyFinetuner(
            self.actor.policy,
            self.actor.preprocessor,
            episodes,
            self.cfg.finetune,
            instruction=self.actor.instruction,
            seed=self.cfg.seed,
        )
        return {"actor": self.actor, "finetuner": self.finetuner}

    def evaluation_policy(self, env):
        """``obs -> action`` of the session's current policy, whole episodes, no interventions."""
        return self.loop.policy_action if self.actor is None else self.actor.env_policy(env)

    def save_checkpoint(self, directory: Path) -> Path:
        """``directory/pretrained_model`` in LeRobot format (+ ``discriminator/`` when wrapped)."""
        directory = Path(directory)
        if self.actor is None:
            return save_lerobot_checkpoint(self.policy, self.stats, directory / "pretrained_model")
        save_lerobot_checkpoint(self.policy, self.stats, directory / "discriminator")
        return self.actor.save_pretrained(directory / "pretrained_model")

    # -- resume state ------------------------------------------------------------------------
    def save_state(self) -> None:
        """Write the resume state next to the old one, then swap, so a crash leaves one whole copy."""
        tmp, old = self.state_dir.with_name("state.tmp"), self.state_dir.with_name("state.old")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        self.policy.save_pretrained(tmp / "policy")
        torch.save(
            {
                "counters": asdict(self.loop.counters),
                "predictor": self.policy.failure_predictor.state_dict(),
                "trainer": self.trainer.state_dict(),
                "expert_pairs": self.expert_pairs.state_dict(),
                "policy_pairs": self.policy_pairs.state_dict(),
                "human_stats": self.human.stats.as_dict(),
                "torch_rng": torch.get_rng_state(),
                "checkpoints_done": sorted(self.checkpoints_done),
                "dataset_episodes": self.recorder.num_episodes,
                **self._wrapped_state(tmp),
            },
            tmp / "loop_state.pt",
        )
        (tmp / "stats.json").write_text(json.dumps(_stats_to_json(self.stats)))
        shutil.rmtree(old, ignore_errors=True)
        if self.state_dir.exists():
            os.replace(self.state_dir, old)
        os.replace(tmp, self.state_dir)
        shutil.rmtree(old, ignore_errors=True)

    def _wrapped_state(self, tmp: Path) -> dict:
        if self.actor is None:
            return {}
        self.actor.policy.save_pretrained(tmp / "actor")
        return {
            "finetuner": self.finetuner.state_dict(),
            "expert_episodes": self.finetuner.episodes.state_dict(),
        }

    def load_state(self) -> None:
        state = torch.load(self.state_dir / "loop_state.pt", weights_only=False)
        self.policy.load_state_dict(
            FirePolicy.from_pretrained(self.state_dir / "policy").state_dict()
        )
        self.policy.failure_predictor.load_state_dict(state["predictor"])
        self.policy.eval()
        self.trainer.load_state_dict(state["trainer"])
        self.expert_pairs.load_state_dict(state["expert_pairs"])
        self.policy_pairs.load_state_dict(state["policy_pairs"])
        self.loop.counters = Counters(**state["counters"])
        for k, v in state["human_stats"].items():
            setattr(self.human.stats, k, v)
        torch.set_rng_state(state["torch_rng"])
        self.checkpoints_done = set(state["checkpoints_done"])
        if self.actor is not None:
            self.actor.load_weights(self.state_dir / "actor")
            self.finetuner.load_state_dict(state["finetuner"])
            self.finetuner.episodes.load_state_dict(state["expert_episodes"])

    # -- the run -----------------------------------------------------------------------------
    def run(self) -> dict:
        cfg = self.cfg
        self.out.mkdir(parents=True, exist_ok=True)
        self.checkpoints_done: set[float] = set()
        resume = bool(cfg.resume) and (self.state_dir / "loop_state.pt").exists()
        if cfg.resume and not resume:
            raise FileNotFoundError(
                f"--resume=true but {self.state_dir} holds no saved session; start without --resume."
            )
        if not resume and self.metrics_path.exists():
            raise FileExistsError(
                f"{self.out} already holds a run; pass --resume=true to continue it or choose another --output_dir."
            )
        self.recorder: SessionRecorder = open_session_dataset(
            self.task, cfg.dataset.repo_id, Path(cfg.dataset.root), self.out / "journal", resume
        )
        try:
            if resume:
                stats = _stats_from_json(json.loads((self.state_dir / "stats.json").read_text()))
                self._build(None, stats)
                self.load_state()
                logging.info("resumed at episode %d", self.loop.counters.episodes)
            else:
                demos = self._initial_frames()
                stats = frame_stats([f for ep in demos for f in ep])
                self._build(demos, stats)
                for frames in demos:
                    self.recorder.save_episode(frames)
                if self.actor is None:
                    info = self.trainer.clone(self.expert_pairs)
                    logging.info("initial clone: %s", info)
                else:  # the checkpoint is the initial BC policy: warm start, no clone
                    logging.info("acting with %s from %s", self.actor.policy.name, cfg.policy.path)
                self.loop.counters.expert_at_last_clone = 0
                self.save_state()
            return self._loop()
        finally:
            self.recorder.close()
            self.env.close()

    def _loop(self) -> dict:
        cfg, loop, c = self.cfg, self.loop, self.loop.counters
        bar = tqdm(
            total=1.0,
            desc=f"FIRE {self.task}",
            unit="budget",
            disable=not self.progress,
            bar_format="{l_bar}{bar}| {n:.0%} [{elapsed}<{remaining}{postfix}]",
        )
        bar.update(min(1.0, cfg.budget.fraction(c)))
        started = time.perf_counter()
        with self.metrics_path.open("a") as metrics_file:
            while not cfg.budget.spent(c):
                seed = episode_seed(LOOP, cfg.seed, c.episodes)
                result = loop.run_episode(seed)
                self.recorder.save_episode(result.frames)
                learn = loop.learn()
                line = {
                    "episode": c.episodes,
                    "env_steps": c.env_steps,
                    "expert_samples": c.expert_samples,
                    "demo_samples": c.demo_samples,
                    **result.metrics(),
                    "beta": self.policy.failure_predictor.beta,
                    "warmed_up": c.warmed_up,
                    "reclones": c.reclones,
                    "lookahead_steps": self.human.stats.lookahead_steps,
                    "wall_s": round(time.perf_counter() - started, 2),
                    **{k: v for k, v in learn.items() if isinstance(v, int | float)},
                }
                metrics_file.write(json.dumps(line) + "\n")
                metrics_file.flush()
                self._maybe_checkpoint()
                self.save_state()
                bar.n = min(1.0, cfg.budget.fraction(c))
                bar.set_postfix(
                    ep=c.episodes,
                    steps=c.env_steps,
                    expert=c.expert_samples,
                    succ=f"{c.successes / c.episodes:.0%}",
                    q=c.queries,
                    fp=c.false_positives,
                    fn=c.false_negatives,
                    beta=self.policy.failure_predictor.beta,
                )
                bar.refresh()
        bar.close()
        final = self.save_checkpoint(self.out / "checkpoints" / "last")
        summary = {
            "task": self.task,
            **asdict(c),
            "human": self.human.stats.as_dict(),
            "final_checkpoint": str(final),
        }
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2))
        return summary

    def _maybe_checkpoint(self) -> None:
        cfg, c = self.cfg, self.loop.counters
        fraction = cfg.budget.fraction(c)
        due = [
            f for f in cfg.checkpoint_fractions if fraction >= f and f not in self.checkpoints_done
        ]
        every = cfg.checkpoint_every_episodes
        if due or (every and c.episodes % every == 0):
            name = f"{c.episodes:06d}"
            self.save_checkpoint(self.out / "checkpoints" / name)
            meta = {
                "episode": c.episodes,
                "env_steps": c.env_steps,
                "expert_samples": c.expert_samples,
                "budget_fraction": fraction,
                "fractions": due,
            }
            (self.out / "checkpoints" / name / "checkpoint.json").write_text(
                json.dumps(meta, indent=2)
            )
            self.checkpoints_done.update(due)


def _hwc_uint8(image) -> np.ndarray:
    """A dataset image (HWC uint8, or CHW float in [0, 1]) as the env's ``pixels``."""
    x = np.asarray(image)
    if x.ndim == 3 and x.shape[0] == 3 and x.shape[-1] != 3:
        x = np.moveaxis(x, 0, -1)
    if x.dtype != np.uint8:
        x = np.clip(np.round(x * 255.0), 0, 255).astype(np.uint8)
    return x


__all__ = [
    "Budget",
    "ExpertConfig",
    "FinetuneConfig",
    "FireSession",
    "LoopConfig",
    "PolicyArgs",
    "TrainerConfig",
]
