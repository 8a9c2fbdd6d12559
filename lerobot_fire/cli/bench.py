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


def _env_rate(env, steps: int, rng: np.random.Generator) -> float:
    horizon = env.spec.max_episode_steps
    env.reset(seed=int(rng.integers(1 << 30)))
    actions = rng.uniform(-1, 1, size=(steps, env.action_space.shape[0])).astype(np.float32)
    start = time.perf_counter()
    t = 0
    for action in actions:
        env.step(action)
        t += 1
        if t == horizon:
            env.reset()
            t = 0
    return steps / (time.perf_counter() - start)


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
        env_rates = [_env_rate(env, steps, rng) for _ in range(repeats)]
        raw_rates = [_raw_rate(env, steps) for _ in range(repeats)]
    finally:
        env.close()
    env_rate, raw_rate = statistics.median(env_rates), statistics.median(raw_rates)
    return {
        "env_steps_per_s": env_rate,
        "raw_steps_per_s": raw_rate,
        "ratio_to_raw": env_rate / raw_rate,
    }


@draccus.wrap()
def bench_cli(cfg: BenchConfig) -> None:
    results = {}
    for task in cfg.tasks:
        r = bench_task(task, cfg.steps, cfg.repeats, cfg.seed)
        results[task] = {k: round(v, 3 if k == "ratio_to_raw" else 1) for k, v in r.items()}
        print(
            f"{task:22s} env {r['env_steps_per_s']:8.1f} steps/s   raw {r['raw_steps_per_s']:8.1f} steps/s"
            f"   ratio {r['ratio_to_raw']:.3f}",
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
