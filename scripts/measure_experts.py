"""Measure the scripted experts: noise-free, with human-like noise, and from perturbed states.

Three measurements per task, each over ``--episodes`` seeded episodes:

* ``clean``: ``ExpertConfig(noise=0)`` from ``env.reset(seed=s)``, ``expert.reset(seed=s)``
  until success or the horizon T (``run_expert_episode``).
* ``noisy``: the same with the default, human-like ``ExpertConfig()`` (noise=1).
* ``recovery``: from ``reset(seed=s)``, ``k`` (``--perturb_steps``, drawn per episode)
  steps of a seeded perturbation (``lerobot_fire.experts.perturbations``: random actions,
  expert-then-random, a lure to a decoy, shoves; in turn per episode) leave the scene in
  an odd state; then the noise-free expert gets a fresh budget of T steps to finish.
  States already within the success radius at the handover are run but not counted.
  States from which the task is physically unsolvable (an object off the table or out
  of the tool's reach, see ``ScriptedExpert.unsolvable_reason``) are excluded from the
  success rate and counted, by reason.

Every episode is seeded by its own index, so the numbers do not depend on ``--jobs``.
Prints a markdown table and writes JSON (and the table) to ``--output_dir``.

    .venv/bin/python scripts/measure_experts.py --episodes 100 --seed 0
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from lerobot_fire.experts.perturbations import PERTURBATIONS, finish, perturb, task_object

CONDITIONS = ("clean", "noisy", "recovery")

_ENVS: dict = {}


def _env(task: str):
    import lerobot_fire.envs as fire_envs

    if task not in _ENVS:
        _ENVS[task] = fire_envs.make(task)
    return _ENVS[task]


class _TimedExpert:
    """Wraps an expert's ``act`` to add up the time it takes."""

    def __init__(self, expert):
        self.expert = expert
        self.seconds = 0.0
        self.calls = 0

    def reset(self, seed=None):
        self.expert.reset(seed=seed)

    def act(self, obs=None):
        start = time.perf_counter()
        action = self.expert.act(obs)
        self.seconds += time.perf_counter() - start
        self.calls += 1
        return action


def run_one(job: tuple[str, str, int, int, tuple[int, int]]) -> dict:
    """One episode of one condition; returns its record."""
    from lerobot_fire.data.demonstrations import run_expert_episode
    from lerobot_fire.experts import ExpertConfig, make_expert

    task, condition, seed, index, (k_low, k_high) = job
    env = _env(task)
    start = time.perf_counter()
    record: dict = {"task": task, "condition": condition, "seed": seed}
    if condition in ("clean", "noisy"):
        config = ExpertConfig(noise=0.0) if condition == "clean" else ExpertConfig()
        expert = _TimedExpert(make_expert(env, config, seed))
        success, steps = run_expert_episode(env, expert, seed)
        record.update(success=bool(success), steps=int(steps))
    else:
        raw = env.unwrapped
        horizon = raw.task.horizon
        rng = np.random.default_rng([seed, 20250101])
        mode = PERTURBATIONS[index % len(PERTURBATIONS)]
        k = int(rng.integers(k_low, k_high + 1))
        env.reset(seed=seed)
        perturb(env, mode, k, rng, seed + 1_000_003)
        expert = _TimedExpert(make_expert(env, ExpertConfig(noise=0.0), seed))
        expert.reset(seed=seed)
        reason = expert.expert.unsolvable_reason()
        distance = float(raw.task_distance())
        _, orn = raw.body_pose(task_object(raw))
        up = float(np.clip(1.0 - 2.0 * (orn[0] ** 2 + orn[1] ** 2), -1.0, 1.0))  # body z . world z
        record.update(
            mode=mode,
            k=k,
            excluded=reason,
            start_distance=distance,
            at_goal=distance < raw.task.success_radius,
            object_tilt_deg=float(np.degrees(np.arccos(up))),
        )
        if reason is None:
            success, steps = finish(env, expert, horizon)
            record.update(success=success, steps=steps)
    record["expert_s"] = expert.seconds
    record["expert_calls"] = expert.calls
    record["wall_s"] = time.perf_counter() - start
    return record


def _rate(records: list[dict]) -> tuple[int, int]:
    ok = sum(bool(r.get("success")) for r in records)
    return ok, len(records)


def summarize(records: list[dict], tasks: list[str]) -> dict:
    out: dict = {}
    for task in tasks:
        mine = [r for r in records if r["task"] == task]
        entry: dict = {}
        for condition in CONDITIONS:
            rs = sorted((r for r in mine if r["condition"] == condition), key=lambda r: r["seed"])
            if not rs:
                continue
            solvable = [r for r in rs if r.get("excluded") is None]
            # From perturbed states, the rate counts only those not already within the success radius.
            counted = [r for r in solvable if not r.get("at_goal")]
            ok, n = _rate(counted)
            calls = sum(r["expert_calls"] for r in rs)
            summary = {
                "episodes": len(rs),
                "successes": ok,
                "evaluated": n,
                "success_rate": ok / n if n else None,
                "mean_steps_success": float(np.mean([r["steps"] for r in solvable if r["success"]]))
                if ok
                else None,
                "failed_seeds": [r["seed"] for r in counted if not r["success"]],
                "expert_ms_per_step": 1000 * sum(r["expert_s"] for r in rs) / max(calls, 1),
                # Everything a step costs (env step + expert), where every step is the expert's.
                "ms_per_step": 1000 * sum(r["wall_s"] for r in rs) / max(calls, 1)
                if condition != "recovery"
                else None,
                "wall_s": sum(r["wall_s"] for r in rs),
            }
            if condition == "recovery":
                aok, an = _rate(solvable)
                summary["already_at_goal"] = an - n
                summary["success_rate_with_at_goal"] = aok / an if an else None
                summary["excluded"] = dict(Counter(r["excluded"] for r in rs if r["excluded"]))
                summary["by_perturbation"] = {}
                for mode in PERTURBATIONS:
                    m = [r for r in counted if r["mode"] == mode]
                    mok, mn = _rate(m)
                    summary["by_perturbation"][mode] = {
                        "successes": mok,
                        "evaluated": mn,
                        "excluded": sum(1 for r in rs if r["mode"] == mode and r["excluded"]),
                        "already_at_goal": sum(
                            1 for r in solvable if r["mode"] == mode and r["at_goal"]
                        ),
                    }
                summary["failed"] = [
                    {"seed": r["seed"], "mode": r["mode"], "k": r["k"]}
                    for r in counted
                    if not r["success"]
                ]
            entry[condition] = summary
        out[task] = entry
    return out


def _cell(summary: dict | None) -> str:
    if summary is None:
        return "-"
    rate = summary["success_rate"]
    if rate is None:
        return "n/a"
    return f"{100 * rate:.0f} % ({summary['successes']}/{summary['evaluated']})"


def table(summary: dict) -> str:
    lines = [
        "| task | noise-free | noisy (noise=1) | mean steps to success, noise-free / noisy "
        "| from perturbed states | excluded (unsolvable) | expert ms/step (of step total) |",
        "|---|---|---|---|---|---|---|",
    ]
    for task, entry in summary.items():
        clean, noisy, rec = entry.get("clean"), entry.get("noisy"), entry.get("recovery")
        steps = " / ".join(
            f"{s['mean_steps_success']:.1f}" if s and s["mean_steps_success"] is not None else "-"
            for s in (clean, noisy)
        )
        excluded = "-"
        if rec is not None:
            total = sum(rec["excluded"].values())
            excluded = f"{total}" + (
                " (" + ", ".join(f"{v} {k}" for k, v in rec["excluded"].items()) + ")"
                if total
                else ""
            )
        calls = [s for s in (clean, noisy, rec) if s]
        ms = np.mean([s["expert_ms_per_step"] for s in calls]) if calls else float("nan")
        totals = [s["ms_per_step"] for s in calls if s.get("ms_per_step") is not None]
        cost = f"{ms:.2f}" + (f" ({np.mean(totals):.2f})" if totals else "")
        lines.append(
            f"| {task} | {_cell(clean)} | {_cell(noisy)} | {steps} | {_cell(rec)} | {excluded} | {cost} |"
        )
    return "\n".join(lines)


def _git_state() -> dict:
    """The commit measured, and whether the code differed from it."""
    import subprocess

    def git(*args: str) -> str:
        try:
            out = subprocess.run(["git", *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return ""
        return out.stdout.strip()

    dirty = git("status", "--porcelain", "--", "lerobot_fire", "scripts")
    return {"commit": git("rev-parse", "HEAD"), "dirty_files": dirty.splitlines()}


def parse_args(argv=None) -> argparse.Namespace:
    from lerobot_fire.envs import TASK_NAMES

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=100, help="episodes per task and condition")
    parser.add_argument("--seed", type=int, default=0, help="episode i uses seed + i")
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=list(TASK_NAMES),
        help=f"tasks to measure (default: all of {TASK_NAMES})",
    )
    parser.add_argument(
        "--conditions",
        nargs="+",
        default=list(CONDITIONS),
        choices=CONDITIONS,
        help="what to measure",
    )
    parser.add_argument(
        "--perturb_steps",
        type=int,
        nargs=2,
        default=(10, 40),
        metavar=("LOW", "HIGH"),
        help="perturbation length k, drawn per episode in [LOW, HIGH]",
    )
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes")
    parser.add_argument("--output_dir", default="outputs/experts")
    parser.add_argument("--no_progress", action="store_true")
    args = parser.parse_args(argv)
    from lerobot_fire.envs import task_spec

    args.tasks = [task_spec(t).name for t in args.tasks]
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    low, high = args.perturb_steps
    if not 0 <= low <= high:
        parser.error("--perturb_steps needs 0 <= LOW <= HIGH")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    jobs = [
        (task, condition, args.seed + i, i, tuple(args.perturb_steps))
        for task in args.tasks
        for condition in args.conditions
        for i in range(args.episodes)
    ]
    start = time.perf_counter()
    records: list[dict] = []
    bar = tqdm(total=len(jobs), desc="expert episodes", unit="ep", disable=args.no_progress)
    if args.jobs > 1:
        with mp.get_context("fork").Pool(args.jobs) as pool:
            for record in pool.imap_unordered(run_one, jobs, chunksize=4):
                records.append(record)
                bar.update(1)
    else:
        for job in jobs:
            records.append(run_one(job))
            bar.update(1)
    bar.close()
    wall = time.perf_counter() - start
    summary = summarize(records, args.tasks)
    md = table(summary)
    print(md)
    print(
        f"\n{args.episodes} episodes per task and condition, seeds {args.seed}..{args.seed + args.episodes - 1}, "
        f"perturbation k in [{args.perturb_steps[0]}, {args.perturb_steps[1]}]; "
        f"wall time {wall:.0f} s with {args.jobs} worker(s)."
    )
    out_dir = Path(args.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = f"experts_seed{args.seed}_n{args.episodes}"
    result = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "args": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()},
        "wall_s": wall,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "git": _git_state(),
        "summary": summary,
        "episodes": sorted(records, key=lambda r: (r["task"], r["condition"], r["seed"])),
    }
    (out_dir / f"{name}.json").write_text(json.dumps(result, indent=1))
    (out_dir / f"{name}.md").write_text(md + "\n")
    print(f"wrote {out_dir / name}.json")
    return result


if __name__ == "__main__":
    main()
