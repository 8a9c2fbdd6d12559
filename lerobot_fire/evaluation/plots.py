"""Success curves from a run's metrics.jsonl."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def rolling(x: np.ndarray, window: int) -> np.ndarray:
    if len(x) == 0:
        return x
    c = np.cumsum(np.insert(x.astype(float), 0, 0.0))
    out = np.empty(len(x))
    for i in range(len(x)):
        lo = max(0, i + 1 - window)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def plot_success_curves(
    metrics_path: Path, out_path: Path, evals: list[dict] | None = None, window: int = 20
) -> Path:
    """Loop success (rolling) and autonomous success against expert samples and env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [
        json.loads(line) for line in Path(metrics_path).read_text().splitlines() if line.strip()
    ]
    success = np.array([r["success"] for r in rows], dtype=float)
    autonomous = np.array([r["success"] and r["correction_steps"] == 0 for r in rows], dtype=float)
    expert = np.array([r["expert_samples"] + r.get("demo_samples", 0) for r in rows])
    steps = np.array([r["env_steps"] for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    for ax, x, label in (
        (axes[0], expert, "expert (s, a) samples, demos included"),
        (axes[1], steps, "env steps"),
    ):
        ax.plot(x, rolling(success, window), label=f"episode success (rolling {window})")
        ax.plot(x, rolling(autonomous, window), label="success without intervention")
        for e in evals or []:
            ax.scatter(
                [e["expert_samples"] if x is expert else e["env_steps"]],
                [e["success_rate"]],
                color="k",
                zorder=3,
                label=f"held-out eval ({e['episodes']} ep)",
            )
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate")
    axes[0].set_ylim(-0.02, 1.02)
    axes[1].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    out_path = Path(out_path)
    fig.savefig(out_path, dpi=100)
    plt.close(fig)
    return out_path
