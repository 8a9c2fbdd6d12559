"""Roll the scripted expert and record its episodes: the initial demonstrations D_E."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from tqdm.auto import tqdm

from lerobot_fire.data.recorder import EpisodeRecorder
from lerobot_fire.experts import ExpertConfig, make_expert


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    steps: int
    recorded: bool


def run_expert_episode(env, expert, seed: int, on_step: Callable | None = None) -> tuple[bool, int]:
    """One episode from ``reset(seed=seed)`` until success or the horizon.

    ``on_step(obs, action, reward, done, success)`` sees every transition, ``obs`` being the
    observation the action was chosen from.
    """
    obs, info = env.reset(seed=seed)
    expert.reset(seed=seed)
    success, steps, done = bool(info["is_success"]), 0, False
    while not done:
        action = expert.act(obs)
        next_obs, reward, terminated, truncated, info = env.step(action)
        success = bool(info["is_success"])
        done = bool(terminated or truncated or success)
        steps += 1
        if on_step is not None:
            on_step(obs, action, reward, done, success)
        obs = next_obs
    return success, steps


def record_demonstrations(
    env,
    recorder: EpisodeRecorder,
    num_episodes: int,
    seed: int,
    expert_config: ExpertConfig | None = None,
    keep_failed: bool = False,
    max_attempts: int | None = None,
    progress: bool = True,
) -> list[EpisodeResult]:
    """Record ``num_episodes`` expert episodes (by default only successful ones).

    Episode ``i`` is reset with seed ``seed + i``, so a run is reproducible; a failed
    attempt is not recorded unless ``keep_failed`` and the next seed is tried, up to
    ``max_attempts`` (default 3 x num_episodes).
    """
    expert = make_expert(env, expert_config, seed)
    max_attempts = max_attempts or 3 * num_episodes
    results: list[EpisodeResult] = []
    recorded = 0
    bar = tqdm(
        total=num_episodes, desc=f"demos {env.unwrapped.task.name}", unit="ep", disable=not progress
    )
    attempt = 0
    while recorded < num_episodes:
        if attempt >= max_attempts:
            bar.close()
            raise RuntimeError(
                f"only {recorded} of {num_episodes} expert episodes succeeded in {max_attempts} attempts; "
                "lower the expert noise or allow failed episodes (--keep_failed=true)."
            )
        episode_seed = seed + attempt
        attempt += 1
        success, steps = run_expert_episode(
            env,
            expert,
            episode_seed,
            on_step=lambda o, a, r, d, s: recorder.add_step(o, a, r, d, s),
        )
        keep = success or keep_failed
        if keep:
            recorder.end_episode()
            recorded += 1
            bar.update(1)
        else:
            recorder.discard_episode()
        results.append(EpisodeResult(episode_seed, success, steps, keep))
        rate = sum(r.success for r in results) / len(results)
        bar.set_postfix(success=f"{rate:.0%}", attempts=attempt)
    bar.close()
    return results
