"""A DAC run on one task: expert data, the TD3/D loop under an env-step budget, evaluations,
checkpoints and resume.

Layout of ``<output_dir>/``::

    config.json     the resolved configuration
    metrics.jsonl   one line per held-out evaluation (success, D and TD3 statistics, speed)
    state.pt        the last checkpoint (networks, optimizers, replay, counters, RNG states)
    summary.json    written at the end: final success over ``final_eval_episodes``, stop reason
    success.png     held-out success against env steps

Expert data: the episodes a FIRE session of the same task and seed starts from, recorded the
same way (``frames_from_expert_episode`` on ``episode_seed(DEMO, seed, attempt)``, failed
attempts discarded). Training episodes use ``episode_seed(DAC, seed, i)`` and evaluations the
held-out ``episode_seeds(EVAL, seed, n)``, as ``lerobot-fire-run`` does.

The training env ends an episode at success (``--terminate_on_success``, default true), a true
termination that leads to the absorbing state; the time limit T is a truncation. The expert
episodes end at success too (that is how they are recorded), so each gets its absorbing pair.

Checkpoints are written after every evaluation, at an episode boundary, atomically (a temporary
file, then ``os.replace``), so an interrupted run (Ctrl-C, SIGTERM, a crash, a kill) resumes
from the last one with ``--resume=true`` and, on CPU, continues exactly as if it had not
stopped. What ran after that checkpoint is lost and redone.
"""

import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from lerobot_fire.baselines.dac.agent import DACAgent, DACConfig
from lerobot_fire.baselines.dac.buffers import ExpertBuffer, ReplayBuffer, with_indicator
from lerobot_fire.cli.common import snake_case
from lerobot_fire.envs import gym_id, task_spec
from lerobot_fire.evaluation.rollouts import success_rate
from lerobot_fire.experts import ExpertConfig
from lerobot_fire.seeds import DAC, EVAL, episode_seed, episode_seeds

# FIRE's initial demonstrations per task (TASKS.md, configs/*.yaml): DAC starts from the same.
PAPER_DEMO_EPISODES = {"PushingXY-v0": 50, "PickAndPlaceXY-v0": 15, "PickAndPlace6Dof-v0": 50}
CHECKPOINT_VERSION = 1
# Fields that may change when a run is resumed; anything else must match the checkpoint.
RESUMABLE_FIELDS = (
    "output_dir",
    "resume",
    "env_steps",
    "eval_every",
    "eval_episodes",
    "final_eval_episodes",
    "converge_success",
    "converge_patience",
    "torch_threads",
)


@dataclass
class DACDemoArgs:
    """The expert episodes D is trained on (the same as a FIRE session's demonstrations)."""

    num_episodes: int | None = None  # default: the task's FIRE setting, 50 / 15 / 50
    expert: ExpertConfig = field(default_factory=ExpertConfig)  # noise 1.0 as in configs/*.yaml


@dataclass
class DACRunConfig:
    task: str = "PushingXY-v0"
    seed: int = 0
    output_dir: str | None = None  # default outputs/dac_<task, snake case>_seed<seed>
    env_steps: int = 300_000  # budget: ten times FIRE's 30,000 (the paper: DAC needs ~10x more)
    eval_every: int = 10_000  # env steps between held-out evaluations (and checkpoints)
    eval_episodes: int = 20  # held-out episodes per evaluation during training
    final_eval_episodes: int = 100  # held-out episodes for the final policy (summary.json)
    # Convergence: stop early once the held-out success is >= converge_success at
    # converge_patience consecutive evaluations (0 never stops early).
    converge_success: float = 0.95
    converge_patience: int = 2
    # Success ends an episode, a true termination into the absorbing state (DAC's treatment of
    # episode ends; the expert episodes end at success too). False runs every episode to T:
    # then every end is a time-limit truncation and neither the replay nor the expert data
    # has absorbing transitions (an ablation: no termination signal at all).
    terminate_on_success: bool = True
    demos: DACDemoArgs = field(default_factory=DACDemoArgs)
    dac: DACConfig = field(default_factory=DACConfig)
    torch_threads: int = 1  # small MLPs train fastest on one thread
    resume: bool = False  # continue from <output_dir>/state.pt (a finished run returns its summary)

    def __post_init__(self) -> None:
        self.task = task_spec(self.task).name
        if self.output_dir is None:
            self.output_dir = f"outputs/dac_{snake_case(self.task)}_seed{self.seed}"
        if self.demos.num_episodes is None:
            self.demos.num_episodes = PAPER_DEMO_EPISODES[self.task]
        minimum = {
            "env_steps": (self.env_steps, 1),
            "eval_every": (self.eval_every, 1),
            "eval_episodes": (self.eval_episodes, 1),
            "final_eval_episodes": (self.final_eval_episodes, 0),
            "converge_patience": (self.converge_patience, 0),
            "demos.num_episodes": (self.demos.num_episodes, 1),
        }
        for name, (value, low) in minimum.items():
            if value < low:
                raise ValueError(f"--{name} must be >= {low}, got {value}.")


class StateNormalizer:
    """agent_pos ++ environment_state, standardized with the expert's mean/std, + indicator 0."""

    def __init__(self, mean: np.ndarray, std: np.ndarray):
        self.mean = np.asarray(mean, np.float32)
        self.std = np.asarray(std, np.float32)
        self.dim = len(self.mean)

    @classmethod
    def fit(cls, raw_states: np.ndarray, std_floor: float) -> "StateNormalizer":
        raw = np.asarray(raw_states, np.float64)
        return cls(raw.mean(0), np.maximum(raw.std(0), std_floor))

    def normalize(self, raw_states: np.ndarray) -> np.ndarray:
        """(..., d) raw states -> (..., d + 1) augmented, normalized states."""
        return with_indicator((np.asarray(raw_states, np.float32) - self.mean) / self.std)

    def __call__(self, obs: dict) -> np.ndarray:
        """One env observation -> its augmented, normalized state (float32, d + 1)."""
        out = np.zeros(self.dim + 1, np.float32)
        agent = obs["agent_pos"]
        out[: len(agent)] = agent
        out[len(agent) : self.dim] = obs["environment_state"]
        out[: self.dim] -= self.mean
        out[: self.dim] /= self.std
        return out

    def state_dict(self) -> dict:
        return {"mean": self.mean.copy(), "std": self.std.copy()}


def raw_state(obs: dict) -> np.ndarray:
    return np.concatenate([obs["agent_pos"], obs["environment_state"]])


def record_expert_episodes(
    task: str, seed: int, num_episodes: int, expert_config: ExpertConfig, progress: bool = True
) -> tuple[list[tuple[np.ndarray, np.ndarray, bool]], int]:
    """FIRE's initial demonstrations: ([(raw states, actions, succeeded)], attempts).

    The same episodes as a FIRE session's (``expert_demonstrations``). Actions are clipped to the env's [-1, 1] box: what the env executed, the range the actor's
    actions live in.
    """
    from lerobot_fire.loop.session import expert_demonstrations  # imports LeRobot (slow)

    env = gym.make(gym_id(task))
    try:
        demos, attempts = expert_demonstrations(env, expert_config, seed, num_episodes, progress)
    finally:
        env.close()
    episodes = []
    for frames in demos:
        states = np.stack([raw_state(f.observation) for f in frames])
        actions = np.clip(np.stack([f.action for f in frames]), -1.0, 1.0)
        episodes.append((states, actions.astype(np.float32), True))
    return episodes, attempts


class _Window:
    """Running means of the update statistics between two evaluations."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.episodes = 0
        self.successes = 0
        self.steps = 0
        self.wall = 0.0
        self.cpu = 0.0

    def add(self, info: dict[str, float]) -> None:
        for k, v in info.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
            self.counts[k] = self.counts.get(k, 0) + 1

    def means(self) -> dict[str, float]:
        return {k: self.sums[k] / self.counts[k] for k in self.sums}


class DACRun:
    """One run directory: builds or restores everything, trains, evaluates, checkpoints."""

    def __init__(self, cfg: DACRunConfig, progress: bool = True):
        self.cfg = cfg
        self.progress = progress
        self.out = Path(cfg.output_dir)
        self.config_path = self.out / "config.json"
        self.metrics_path = self.out / "metrics.jsonl"
        self.summary_path = self.out / "summary.json"
        self.state_path = self.out / "state.pt"
        self.plot_path = self.out / "success.png"
        spec = task_spec(cfg.task)
        self.state_dim = len(spec.agent_pos_names) + len(spec.environment_state_names) + 1
        self.action_dim = spec.action_dim

    # -- set-up ------------------------------------------------------------------------------
    def _build(self, normalizer: StateNormalizer, expert: ExpertBuffer) -> None:
        cfg = self.cfg
        self.norm = normalizer
        self.expert = expert
        self.agent = DACAgent(self.state_dim, self.action_dim, cfg.dac, seed=cfg.seed)
        self.replay = ReplayBuffer(self.state_dim, self.action_dim, cfg.dac.replay_capacity)
        self.rng = np.random.default_rng(cfg.seed)
        self.env_steps = 0
        self.episodes = 0
        self.next_eval = 0
        self.last_eval_step = -1
        self.history: list[dict] = []
        self.stop_reason: str | None = None
        self.wall_before = 0.0  # training wall time of earlier sessions of this run
        self.demo_info: dict = {}

    def _fresh(self) -> None:
        cfg = self.cfg
        episodes, attempts = record_expert_episodes(
            cfg.task, cfg.seed, cfg.demos.num_episodes, cfg.demos.expert, self.progress
        )
        normalizer = StateNormalizer.fit(
            np.concatenate([s for s, _, _ in episodes]), cfg.dac.state_std_floor
        )
        expert = ExpertBuffer.from_episodes(
            [(normalizer.normalize(s), a, t and cfg.terminate_on_success) for s, a, t in episodes],
            self.state_dim,
        )
        self._build(normalizer, expert)
        self.demo_info = {
            "demo_episodes": len(episodes),
            "demo_attempts": attempts,
            "demo_pairs": int(sum(len(s) for s, _, _ in episodes)),
            "expert_pairs_with_absorbing": len(expert),
        }

    # -- checkpoint --------------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        """Everything a resume needs, written next to the old file and swapped in atomically."""
        state = {
            "version": CHECKPOINT_VERSION,
            "config": asdict(self.cfg),
            "agent": self.agent.state_dict(),
            "replay": self.replay.state_dict(),
            "expert": self.expert.state_dict(),
            "normalizer": self.norm.state_dict(),
            "counters": {
                "env_steps": self.env_steps,
                "episodes": self.episodes,
                "next_eval": self.next_eval,
                "last_eval_step": self.last_eval_step,
            },
            "history": self.history,
            "stop_reason": self.stop_reason,
            "wall_s": self.wall_before + (time.perf_counter() - self._session_start),
            "demo_info": self.demo_info,
            "numpy_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
        }
        tmp = self.state_path.with_name(self.state_path.name + ".tmp")
        with open(tmp, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.state_path)

    def load_checkpoint(self) -> None:
        state = torch.load(self.state_path, weights_only=False)
        if state.get("version") != CHECKPOINT_VERSION:
            raise ValueError(
                f"{self.state_path}: unknown checkpoint version {state.get('version')}."
            )
        self._check_same_run(state["config"])
        norm = StateNormalizer(state["normalizer"]["mean"], state["normalizer"]["std"])
        self._build(norm, ExpertBuffer.from_state_dict(state["expert"]))
        self.agent.load_state_dict(state["agent"])
        self.replay.load_state_dict(state["replay"])
        for k, v in state["counters"].items():
            setattr(self, k, v)
        self.history = list(state["history"])
        self.stop_reason = state["stop_reason"]
        self.wall_before = float(state["wall_s"])
        self.demo_info = state["demo_info"]
        self.rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])

    def _check_same_run(self, saved: dict) -> None:
        current = asdict(self.cfg)
        # A setting added after the checkpoint was written ran with its default then.
        saved = _fill_missing(saved, asdict(DACRunConfig(task=self.cfg.task)))
        diff = [
            f"{k}: checkpoint {saved.get(k)!r}, now {current[k]!r}"
            for k in current
            if k not in RESUMABLE_FIELDS and saved.get(k) != current[k]
        ]
        if diff:
            raise ValueError(
                f"--resume=true with settings that differ from the run in {self.out}: "
                + "; ".join(diff)
                + f". Resume with the same flags, or --config_path={self.config_path}."
            )

    # -- the run -----------------------------------------------------------------------------
    def run(self) -> dict:
        cfg = self.cfg
        self._session_start = time.perf_counter()
        if cfg.resume and self.summary_path.exists():
            logging.info("%s is finished; returning its summary", self.out)
            return json.loads(self.summary_path.read_text())
        if cfg.resume and not self.state_path.exists():
            raise FileNotFoundError(
                f"--resume=true but {self.state_path} does not exist; start without --resume."
            )
        if not cfg.resume and (self.state_path.exists() or self.metrics_path.exists()):
            raise FileExistsError(
                f"{self.out} already holds a run; pass --resume=true to continue it or choose another --output_dir."
            )
        self.out.mkdir(parents=True, exist_ok=True)
        torch.set_num_threads(cfg.torch_threads)
        if cfg.resume:
            self.load_checkpoint()
            logging.info("resumed at env step %d (episode %d)", self.env_steps, self.episodes)
        else:
            self._fresh()
        self.config_path.write_text(json.dumps(asdict(cfg), indent=2, default=str) + "\n")
        # The checkpoint's history is the truth: drop lines written after it (a kill between the
        # two writes), so that metrics.jsonl never repeats an evaluation.
        self.metrics_path.write_text("".join(json.dumps(line) + "\n" for line in self.history))
        self.env = gym.make(gym_id(cfg.task), terminate_on_success=cfg.terminate_on_success)
        self.eval_env = gym.make(gym_id(cfg.task))
        try:
            if self.stop_reason is None:
                self._train()
            return self._finish()
        finally:
            self.env.close()
            self.eval_env.close()

    def _train(self) -> None:
        cfg = self.cfg
        bar = tqdm(
            total=cfg.env_steps,
            initial=min(self.env_steps, cfg.env_steps),
            desc=f"DAC {cfg.task}",
            unit="step",
            disable=not self.progress,
            smoothing=0.05,
        )
        self.window = _Window()
        try:
            while True:
                due = self.env_steps >= self.next_eval or self.env_steps >= cfg.env_steps
                if due and self.last_eval_step != self.env_steps:
                    line = self._evaluate()
                    bar.set_postfix_str(self._postfix(line), refresh=True)
                    if self._converged():
                        self.stop_reason = "converged"
                        break
                if self.env_steps >= cfg.env_steps:
                    self.stop_reason = "budget"
                    break
                steps = self._train_episode()
                bar.update(min(steps, max(0, cfg.env_steps - bar.n)))
        finally:
            bar.close()
        self.save_checkpoint()

    def _converged(self) -> bool:
        k = self.cfg.converge_patience
        return (
            k > 0
            and len(self.history) >= k
            and all(h["success_rate"] >= self.cfg.converge_success for h in self.history[-k:])
        )

    def _train_episode(self) -> int:
        """One episode with exploration, then its share of D and TD3 updates (DAC code's order)."""
        cfg, agent, replay, rng, env = self.cfg.dac, self.agent, self.replay, self.rng, self.env
        wall0, cpu0 = time.perf_counter(), time.process_time()
        agent.set_actor_lr_for(self.env_steps)
        random_episode = agent.actor_updates == 0  # DAC code: random until the actor has trained
        obs, _ = env.reset(seed=episode_seed(DAC, self.cfg.seed, self.episodes))
        state = self.norm(obs)
        steps, success = 0, False
        with torch.no_grad():
            while True:
                if random_episode or len(replay) < cfg.random_steps:
                    action = rng.uniform(-1.0, 1.0, self.action_dim).astype(np.float32)
                else:
                    action = agent.act(state) + rng.normal(
                        0.0, cfg.exploration_noise, self.action_dim
                    )
                    action = np.clip(action, -1.0, 1.0).astype(np.float32)
                obs, _, terminated, truncated, info = env.step(action)
                next_state = self.norm(obs)
                replay.add_step(state, action, next_state, bool(terminated))
                steps += 1
                if terminated or truncated:
                    success = bool(info["is_success"])
                    break
                state = next_state
        self.env_steps += steps
        self.episodes += 1
        w = self.window
        w.episodes += 1
        w.successes += int(success)
        w.steps += steps
        if len(replay) >= cfg.min_replay_size:
            for _ in range(steps):
                es, ea = self.expert.sample(cfg.batch_size, rng)
                ps, pa, _ = replay.sample(cfg.batch_size, rng)
                w.add(agent.update_discriminator(es, ea, ps, pa))
            for _ in range(steps * cfg.updates_per_step):
                w.add(agent.update_td3(*replay.sample(cfg.batch_size, rng)))
        w.wall += time.perf_counter() - wall0
        w.cpu += time.process_time() - cpu0
        return steps

    def _policy_action(self, obs: dict) -> np.ndarray:
        return self.agent.act(self.norm(obs))

    def _evaluate(self) -> dict:
        """Held-out success of the deterministic actor, a metrics line, then a checkpoint."""
        cfg, w = self.cfg, self.window
        seeds = episode_seeds(EVAL, cfg.seed, cfg.eval_episodes)
        rate, _ = success_rate(self.eval_env, self._policy_action, seeds, progress=False)
        line = {
            "eval": len(self.history),
            "env_steps": self.env_steps,
            "episodes": self.episodes,
            "success_rate": rate,
            "eval_episodes": cfg.eval_episodes,
            "train_success_rate": w.successes / w.episodes if w.episodes else None,
            "train_episode_len": w.steps / w.episodes if w.episodes else None,
            **{k: round(v, 6) for k, v in sorted(w.means().items())},
            "absorbing_reward": round(self.agent.absorbing_reward(), 6),
            "actor_lr": self.agent.actor_opt.param_groups[0]["lr"],
            "critic_updates": self.agent.critic_updates,
            "actor_updates": self.agent.actor_updates,
            "replay_size": len(self.replay),
            "steps_per_s": round(w.steps / w.wall, 1) if w.wall > 0 else None,
            "cpu_steps_per_s": round(w.steps / w.cpu, 1) if w.cpu > 0 else None,
            "wall_s": round(self.wall_before + time.perf_counter() - self._session_start, 1),
        }
        self.history.append(line)
        self.last_eval_step = self.env_steps
        self.next_eval = (self.env_steps // cfg.eval_every + 1) * cfg.eval_every
        self.window = _Window()
        # Checkpoint first, then the metrics line: a kill in between loses nothing (the resume
        # rewrites metrics.jsonl from the checkpoint's history).
        self.save_checkpoint()
        with self.metrics_path.open("a") as f:
            f.write(json.dumps(line) + "\n")
        return line

    @staticmethod
    def _postfix(line: dict) -> str:
        parts = [f"ep={line['episodes']}", f"eval={line['success_rate']:.0%}"]
        for key, label in (("d_expert", "De"), ("d_policy", "Dp"), ("q", "Q"), ("reward", "r")):
            if key in line:
                parts.append(f"{label}={line[key]:.2f}")
        if line.get("steps_per_s"):
            parts.append(f"{line['steps_per_s']:.0f}st/s")
        return " ".join(parts)

    def _finish(self) -> dict:
        """Final held-out evaluation, plot and summary.json."""
        cfg = self.cfg
        final_rate = None
        if cfg.final_eval_episodes > 0:
            seeds = episode_seeds(EVAL, cfg.seed, cfg.final_eval_episodes)
            final_rate, _ = success_rate(
                self.eval_env,
                self._policy_action,
                seeds,
                progress=self.progress,
                desc="final held-out eval",
            )
        wall = self.wall_before + time.perf_counter() - self._session_start
        train_steps = [h for h in self.history if h.get("steps_per_s")]
        summary = {
            "method": "DAC",
            "task": cfg.task,
            "seed": cfg.seed,
            "stop_reason": self.stop_reason,
            "env_steps": self.env_steps,
            "env_steps_budget": cfg.env_steps,
            "episodes": self.episodes,
            "final_success_rate": final_rate,
            "final_eval_episodes": cfg.final_eval_episodes,
            "last_eval_success_rate": self.history[-1]["success_rate"] if self.history else None,
            "best_eval_success_rate": max((h["success_rate"] for h in self.history), default=None),
            "evaluations": len(self.history),
            "mean_steps_per_s": (
                round(np.mean([h["steps_per_s"] for h in train_steps]), 1) if train_steps else None
            ),
            "wall_s": round(wall, 1),
            **self.demo_info,
            "plot": str(self.plot_path),
        }
        plot_dac_success(self.history, self.plot_path, summary)
        self.summary_path.write_text(json.dumps(summary, indent=2) + "\n")
        return summary


def _fill_missing(saved: dict, defaults: dict) -> dict:
    """``saved`` with the keys it lacks taken from ``defaults``, recursively."""
    out = dict(saved)
    for key, value in defaults.items():
        if key not in out:
            out[key] = value
        elif isinstance(value, dict) and isinstance(out[key], dict):
            out[key] = _fill_missing(out[key], value)
    return out


def plot_dac_success(history: list[dict], path: Path, summary: dict | None = None) -> Path:
    """Held-out success (and, right, D on expert vs policy pairs) against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [h["env_steps"] for h in history]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    ax = axes[0]
    ax.plot(steps, [h["success_rate"] for h in history], "o-", ms=3, label="held-out success")
    train = [
        (h["env_steps"], h["train_success_rate"])
        for h in history
        if h["train_success_rate"] is not None
    ]
    if train:
        ax.plot(*zip(*train, strict=True), "--", alpha=0.6, label="training episodes (noisy)")
    if summary and summary.get("final_success_rate") is not None:
        ax.scatter(
            [summary["env_steps"]],
            [summary["final_success_rate"]],
            marker="*",
            s=120,
            color="k",
            zorder=3,
            label=f"final ({summary['final_eval_episodes']} ep)",
        )
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax = axes[1]
    for key, label in (("d_expert", "D(expert)"), ("d_policy", "D(policy)")):
        pts = [(h["env_steps"], h[key]) for h in history if key in h]
        if pts:
            ax.plot(*zip(*pts, strict=True), label=label)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean D")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    title = f"DAC on {summary['task']}, seed {summary['seed']}" if summary else "DAC"
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def run_dac(cfg: DACRunConfig, progress: bool = True) -> dict:
    """The whole run (or its resume); returns the summary."""
    return DACRun(cfg, progress=progress).run()
