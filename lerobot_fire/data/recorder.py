"""Write env steps into a LeRobotDataset (v3.0), one ``save_episode`` per finished episode."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from lerobot_fire.data.features import (
    ACTION_KEY,
    DONE_KEY,
    ENV_STATE_KEY,
    IMAGE_KEY,
    REWARD_KEY,
    STATE_KEY,
    SUCCESS_KEY,
    dataset_features,
)
from lerobot_fire.envs import FPS, task_spec


class EpisodeRecorder:
    """Frames go into LeRobot's episode buffer; ``end_episode`` writes them to disk at once.

    Saving per episode is what makes a crash or Ctrl-C lose at most the episode in
    progress. ``finalize`` must run before the dataset is read (LeRobot's rule), and
    runs from ``close`` and the context manager.
    """

    def __init__(self, dataset, task: str):
        self.dataset = dataset
        self.spec = task_spec(task)
        self.instruction = self.spec.instruction
        self._frames_in_episode = 0
        self._finalized = False

    @classmethod
    def create(
        cls,
        task: str,
        repo_id: str,
        root: str | Path,
        with_images: bool = False,
        image_size: int = 96,
        use_videos: bool = False,
        extra_features: dict[str, dict] | None = None,
    ) -> EpisodeRecorder:
        import datasets
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        datasets.disable_progress_bars()  # one "Map" bar per saved episode drowns our own bar

        root = Path(root)
        if root.exists():
            raise FileExistsError(
                f"dataset root {root} already exists; choose a new --dataset.root or delete it "
                "(LeRobot writes a new dataset into an empty folder)."
            )
        features = dataset_features(task, with_images, image_size, use_videos, extra_features)
        dataset = LeRobotDataset.create(
            repo_id=repo_id, fps=FPS, features=features, root=root, use_videos=use_videos
        )
        return cls(dataset, task)

    @property
    def num_episodes(self) -> int:
        return self.dataset.meta.total_episodes

    @property
    def num_frames(self) -> int:
        return self.dataset.meta.total_frames

    def add_step(
        self,
        observation: dict[str, np.ndarray],
        action: np.ndarray,
        reward: float,
        done: bool,
        success: bool,
        **extra: Any,
    ) -> None:
        """One frame: the observation the action was chosen from, the action, and what followed."""
        frame = {
            STATE_KEY: np.asarray(observation["agent_pos"], dtype=np.float32),
            ENV_STATE_KEY: np.asarray(observation["environment_state"], dtype=np.float32),
            ACTION_KEY: np.asarray(action, dtype=np.float32),
            REWARD_KEY: np.array([reward], dtype=np.float32),
            DONE_KEY: np.array([done], dtype=bool),
            SUCCESS_KEY: np.array([success], dtype=bool),
            "task": self.instruction,
        }
        if IMAGE_KEY in self.dataset.features:
            frame[IMAGE_KEY] = observation["pixels"]
        for key, value in extra.items():
            feature = self.dataset.features.get(key)
            if feature is None:
                raise KeyError(
                    f"{key!r} is not a feature of this dataset; declare it in extra_features."
                )
            frame[key] = np.asarray(value, dtype=feature["dtype"]).reshape(feature["shape"])
        self.dataset.add_frame(frame)
        self._frames_in_episode += 1

    def end_episode(self) -> None:
        if self._frames_in_episode == 0:
            return
        self.dataset.save_episode()
        self._frames_in_episode = 0

    def discard_episode(self) -> None:
        self.dataset.clear_episode_buffer()
        self._frames_in_episode = 0

    def close(self) -> None:
        """Drop an unfinished episode and finalize, so what was saved loads."""
        if self._finalized:
            return
        if self._frames_in_episode:
            self.discard_episode()
        self.dataset.finalize()
        self._finalized = True

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
