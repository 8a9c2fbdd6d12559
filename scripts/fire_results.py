"""Run FIRE with the simulated human on the given tasks (paper configs) and tabulate the results.

    .venv/bin/python scripts/fire_results.py --tasks pushing_xy pick_and_place_xy pick_and_place_6dof \\
        --seed 0 --out outputs/results

Each task runs ``lerobot-fire-run --config_path=configs/<task>.yaml`` (two at a time: the machine
has two cores), resuming runs that were interrupted; the table goes to ``<out>/results.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

BIN = Path(sys.executable).parent


def run_task(task: str, seed: int, out: Path, extra: list[str]) -> Path:
    run_dir = out / f"{task}_seed{seed}"
    if (run_dir / "summary.json").exists() and "eval" in json.loads(
        (run_dir / "summary.json").read_text()
    ):
        return run_dir
    args = [
        str(BIN / "lerobot-fire-run"),
        f"--config_path=configs/{task}.yaml",
        f"--seed={seed}",
        f"--output_dir={run_dir}",
    ]
    if (run_dir / "state" / "loop_state.pt").exists():
        args.append("--resume=true")
    log = (out / f"{task}_seed{seed}.log").open("w")
    subprocess.run(
        args + extra,
        check=True,
        stdout=log,
        stderr=subprocess.STDOUT,
        env={**os.environ, "HF_HUB_OFFLINE": "1"},
    )
    return run_dir


def row(run_dir: Path) -> str:
    s = json.loads((run_dir / "summary.json").read_text())
    h = s.get("human", {})
    return (
        f"| {s['task']} | {s['eval']['success_rate']:.0%} ({s['eval']['episodes']} ep) | {s['env_steps']} | "
        f"{s['demo_samples']} + {s['expert_samples']} | {s['queries']} | {s['true_positives']} / {s['false_positives']} | "
        f"{s['false_negatives']} | {s['correction_steps']} | {h.get('lookahead_steps', '')} | {s.get('final_beta', '')} | "
        f"{s.get('wall_s', 0) / 60:.1f} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--tasks", nargs="+", default=["pushing_xy", "pick_and_place_xy", "pick_and_place_6dof"]
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="outputs/results")
    ap.add_argument("--jobs", type=int, default=2)
    args, extra = ap.parse_known_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(args.jobs) as pool:
        dirs = list(pool.map(lambda t: run_task(t, args.seed, out, extra), args.tasks))
    lines = [
        "| task | held-out success | env steps | expert samples (demos + loop) | queries | TP / FP | FN | correction steps | look-ahead steps | final beta | wall (min) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *[row(d) for d in dirs],
    ]
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
