"""``lerobot-fire-collect``: record scripted expert demonstrations into a LeRobotDataset.

Example::

    lerobot-fire-collect --env.task=PushingXY-v0 --num_episodes=50 --seed=0 \\
        --dataset.repo_id=local/pushing_demos --dataset.root=outputs/demos/pushing --expert.noise=1
"""

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import draccus
import gymnasium as gym

from lerobot_fire.cli.common import (
    DatasetArgs,
    TaskEnvArgs,
    default_repo_id,
    snake_case,
    write_json,
)
from lerobot_fire.data.demonstrations import EpisodeResult, record_demonstrations
from lerobot_fire.data.recorder import EpisodeRecorder
from lerobot_fire.envs import gym_id
from lerobot_fire.experts import ExpertConfig


@dataclass
class CollectConfig:
    env: TaskEnvArgs = field(default_factory=TaskEnvArgs)
    dataset: DatasetArgs = field(default_factory=DatasetArgs)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    num_episodes: int = 50
    seed: int = 0
    keep_failed: bool = (
        False  # record failed expert episodes too (default: retry with the next seed)
    )
    output_dir: str | None = None  # default outputs/collect_<task>_seed<seed>

    def __post_init__(self) -> None:
        if self.num_episodes < 1:
            raise ValueError(f"--num_episodes must be >= 1, got {self.num_episodes}.")
        if self.output_dir is None:
            self.output_dir = f"outputs/collect_{snake_case(self.env.task)}_seed{self.seed}"
        if self.dataset.repo_id is None:
            self.dataset.repo_id = default_repo_id(self.env.task)
        if self.dataset.root is None:
            self.dataset.root = str(Path(self.output_dir) / "dataset")


def collect(
    cfg: CollectConfig, progress: bool = True
) -> "tuple[EpisodeRecorder, list[EpisodeResult]]":
    """Record the episodes, finalize the dataset, write ``collect.json``; return the recorder."""
    out = Path(cfg.output_dir)
    write_json(out / "collect_config.json", asdict(cfg))
    with_images = cfg.env.obs_type == "pixels_state"
    env = gym.make(gym_id(cfg.env.task), obs_type=cfg.env.obs_type, image_size=cfg.env.image_size)
    recorder = EpisodeRecorder.create(
        cfg.env.task,
        cfg.dataset.repo_id,
        cfg.dataset.root,
        with_images=with_images,
        image_size=cfg.env.image_size,
        use_videos=cfg.dataset.use_videos,
    )
    try:
        results = record_demonstrations(
            env,
            recorder,
            cfg.num_episodes,
            cfg.seed,
            cfg.expert,
            keep_failed=cfg.keep_failed,
            progress=progress,
        )
    finally:
        recorder.close()
        env.close()
    summary = {
        "task": cfg.env.task,
        "episodes_recorded": recorder.num_episodes,
        "frames": recorder.num_frames,
        "attempts": len(results),
        "expert_success_rate": sum(r.success for r in results) / len(results),
        "expert_noise": cfg.expert.noise,
        "seed": cfg.seed,
        "dataset_root": cfg.dataset.root,
        "repo_id": cfg.dataset.repo_id,
        "episodes": [asdict(r) for r in results],
    }
    write_json(out / "collect.json", summary)
    if cfg.dataset.push_to_hub:
        recorder.dataset.push_to_hub()
    return recorder, results


@draccus.wrap()
def collect_cli(cfg: CollectConfig) -> None:
    recorder, results = collect(cfg)
    rate = sum(r.success for r in results) / len(results)
    logging.info("expert success %.1f%% over %d attempts", 100 * rate, len(results))
    print(
        f"Recorded {recorder.num_episodes} episodes ({recorder.num_frames} frames) of {cfg.env.task} "
        f"to {cfg.dataset.root} (repo_id {cfg.dataset.repo_id}); expert success {rate:.1%} "
        f"over {len(results)} attempts."
    )


def main() -> None:
    collect_cli()


if __name__ == "__main__":
    main()
