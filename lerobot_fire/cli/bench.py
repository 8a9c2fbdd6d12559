"""``lerobot-fire-bench``: env steps per second against the raw physics rate of the same scene.

The raw rate is the ceiling: the same bodies, ``stepSimulation()`` ten times per step,
no control, no observation. The ratio says how much the env's own work costs on top.
The last line printed is a JSON object (``env_steps_per_s``, ``raw_steps_per_s``,
``ratio_to_raw`` per task) for scripts.
"""

import json
import platform
import statistics
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import draccus
import gymnasium as gym
import numpy as np
import pybullet as p

from lerobot_fire.cli.common import write_json
from lerobot_fire.envs import TASK_NAMES, gym_id
from lerobot_fire.envs.base_env import ACTION_REPEAT


@dataclass
class BenchConfig:
    tasks: list[str] = field(default_factory=lambda: list(TASK_NAMES))
    steps: int = 3000  # env steps per repeat
    repeats: int = 3  # the median over repeats is reported
    seed: int = 0
    output_dir: str | None = "outputs/bench"


def _env_rate(
    env, steps: int, rng: np.random.Generator, time_physics: bool = False
) -> tuple[float, float]:
    """Env steps/s with random actions (resets included); with ``time_physics``, also the share of
    that time spent in ``stepSimulation`` (the timer itself slows the step, so the rate of that run
    is not the one reported)."""
    horizon = env.spec.max_episode_steps
    env.reset(seed=int(rng.integers(1 << 30)))
    actions = rng.uniform(-1, 1, size=(steps, env.action_space.shape[0])).astype(np.float32)
    physics = [0.0]
    step_simulation = p.stepSimulation

    def timed_step(**kwargs):
        t0 = time.perf_counter()
        step_simulation(**kwargs)
        physics[0] += time.perf_counter() - t0

    if time_physics:
        p.stepSimulation = timed_step  # the env calls pybullet.stepSimulation through this module
    try:
        start = time.perf_counter()
        t = 0
        for action in actions:
            env.step(action)
            t += 1
            if t == horizon:
                env.reset()
                t = 0
        total = time.perf_counter() - start
    finally:
        p.stepSimulation = step_simulation
    return steps / total, (physics[0] / total if time_physics else float("nan"))


def _raw_rate(env, steps: int) -> float:
    client = env.unwrapped.client
    env.reset(seed=0)
    step = p.stepSimulation
    start = time.perf_counter()
    for _ in range(steps):
        for _ in range(ACTION_REPEAT):
            step(physicsClientId=client)
    return steps / (time.perf_counter() - start)


def bench_task(task: str, steps: int, repeats: int, seed: int) -> dict:
    env = gym.make(gym_id(task))
    rng = np.random.default_rng(seed)
    try:
        _env_rate(env, min(steps, 200), rng)  # warm-up
        env_rate = statistics.median([_env_rate(env, steps, rng)[0] for _ in range(repeats)])
        raw_rate = statistics.median([_raw_rate(env, steps) for _ in range(repeats)])
        _, physics_share = _env_rate(env, steps, rng, time_physics=True)
    finally:
        env.close()
    return {
        "env_steps_per_s": env_rate,
        "raw_steps_per_s": raw_rate,
        "ratio_to_raw": env_rate / raw_rate,
        # The same comparison against the physics of the states the env actually visits (the
        # idle scene of the raw rate is cheaper to simulate than a moving arm pushing things).
        "physics_share_of_env_step": physics_share,
    }


@draccus.wrap()
def bench_cli(cfg: BenchConfig) -> None:
    results = {}
    for task in cfg.tasks:
        r = bench_task(task, cfg.steps, cfg.repeats, cfg.seed)
        results[task] = {k: round(v, 1 if k.endswith("per_s") else 3) for k, v in r.items()}
        print(
            f"{task:22s} env {r['env_steps_per_s']:8.1f} steps/s   raw {r['raw_steps_per_s']:8.1f} steps/s"
            f"   ratio {r['ratio_to_raw']:.3f}   physics share of an env step {r['physics_share_of_env_step']:.3f}",
            flush=True,
        )
    if cfg.output_dir:
        write_json(
            Path(cfg.output_dir) / "bench.json",
            {
                "config": asdict(cfg),
                "machine": platform.processor() or platform.machine(),
                "results": results,
            },
        )
    print(json.dumps(results))


def main() -> None:
    bench_cli()


if __name__ == "__main__":
    main()
