"""``lerobot-fire-report``: the main job until the FIRE loop exists.

Collects scripted demonstrations on every task (the paper's initial data sizes),
renders one picture strip per task (start, middle, end of a demonstration), and writes
``report.md`` with the expert's success rates next to the datasets.
"""

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import draccus
import gymnasium as gym
import numpy as np

from lerobot_fire.cli.collect import CollectConfig, collect
from lerobot_fire.cli.common import (
    DatasetArgs,
    TaskEnvArgs,
    default_repo_id,
    snake_case,
    write_json,
)
from lerobot_fire.data.demonstrations import run_expert_episode
from lerobot_fire.envs import TASK_NAMES, gym_id
from lerobot_fire.experts import ExpertConfig, make_expert

PAPER_DEMO_EPISODES = {"PushingXY-v0": 50, "PickAndPlaceXY-v0": 15, "PickAndPlace6Dof-v0": 50}


@dataclass
class ReportConfig:
    output_dir: str = "outputs/demos"
    tasks: list[str] = field(default_factory=lambda: list(TASK_NAMES))
    num_episodes: int | None = None  # default: the paper's initial demonstrations per task
    seed: int = 0
    expert: ExpertConfig = field(default_factory=ExpertConfig)


def render_strip(task: str, seed: int, path: Path) -> None:
    """Start, middle and end of one noise-free expert episode, side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = gym.make(gym_id(task))
    expert = make_expert(env, ExpertConfig(noise=0.0), seed)
    frames: list[np.ndarray] = []
    env.reset(seed=seed)
    frames.append(env.render())
    shots: list[np.ndarray] = []
    success, steps = run_expert_episode(
        env, expert, seed, on_step=lambda *a: shots.append(env.render())
    )
    env.close()
    frames = [frames[0], shots[len(shots) // 2], shots[-1]]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.3))
    for ax, img, title in zip(axes, frames, ("start", "middle", "end"), strict=True):
        ax.imshow(img)
        ax.set_title(f"{task}: {title}")
        ax.axis("off")
    fig.suptitle(
        f"noise-free expert, seed {seed}: {'success' if success else 'failure'} in {steps} steps"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


@draccus.wrap()
def report_cli(cfg: ReportConfig) -> None:
    out = Path(cfg.output_dir)
    if out.exists() and any(out.iterdir()):
        stamp = time.strftime("%Y%m%d_%H%M%S")
        out = out.with_name(f"{out.name}_{stamp}")
    write_json(out / "report_config.json", asdict(cfg))
    rows = []
    for task in cfg.tasks:
        name = snake_case(task)
        n = cfg.num_episodes or PAPER_DEMO_EPISODES[task]
        started = time.perf_counter()
        collect_cfg = CollectConfig(
            env=TaskEnvArgs(task=task),
            dataset=DatasetArgs(repo_id=default_repo_id(task), root=str(out / name / "dataset")),
            expert=cfg.expert,
            num_episodes=n,
            seed=cfg.seed,
            output_dir=str(out / name),
        )
        recorder, results = collect(collect_cfg)
        seconds = time.perf_counter() - started
        picture = out / name / "expert.png"
        render_strip(task, cfg.seed, picture)
        successes = sum(r.success for r in results)
        rows.append(
            {
                "task": task,
                "episodes": recorder.num_episodes,
                "frames": recorder.num_frames,
                "attempts": len(results),
                "successes": successes,
                "success_rate": successes / len(results),
                "seconds": seconds,
                "dataset": str(out / name / "dataset"),
                "repo_id": collect_cfg.dataset.repo_id,
                "picture": str(picture.relative_to(out)),
            }
        )
    write_json(out / "report.json", rows)
    lines = [
        "# Scripted demonstrations",
        "",
        f"Expert noise {cfg.expert.noise} (action noise std {cfg.expert.action_noise_std}, hesitation "
        f"probability {cfg.expert.hesitation_prob}), seeds from {cfg.seed}. Failed attempts are not recorded.",
        "",
        "| task | recorded episodes | frames | expert success (attempts) | time (s) | dataset |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['episodes']} | {r['frames']} | {r['success_rate']:.1%} "
            f"({r['successes']}/{r['attempts']}) | {r['seconds']:.1f} | `{r['dataset']}` |"
        )
    lines.append("")
    for r in rows:
        lines += [f"## {r['task']}", "", f"![{r['task']}]({r['picture']})", ""]
    (out / "report.md").write_text("\n".join(lines))
    print(f"Report: {out / 'report.md'}")


def main() -> None:
    report_cli()


if __name__ == "__main__":
    main()
