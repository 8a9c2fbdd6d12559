"""Held-out success of a policy without interventions, on the bare env (fast, no vector env)."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
from tqdm.auto import tqdm


def success_rate(
    env,
    act: Callable[[dict], np.ndarray],
    seeds: Iterable[int],
    progress: bool = True,
    desc: str = "eval",
) -> tuple[float, list[bool]]:
    """Run one full episode per seed with ``act``; success = ``info['is_success']`` at any step."""
    seeds = list(seeds)
    horizon = env.spec.max_episode_steps if env.spec else env.unwrapped.task.horizon
    outcomes = []
    for seed in tqdm(seeds, desc=desc, unit="ep", disable=not progress):
        obs, info = env.reset(seed=seed)
        success = bool(info["is_success"])
        for _ in range(horizon):
            obs, _, terminated, truncated, info = env.step(act(obs))
            if info["is_success"]:
                success = True
                break
            if terminated or truncated:
                break
        outcomes.append(success)
    return float(np.mean(outcomes)) if outcomes else float("nan"), outcomes
