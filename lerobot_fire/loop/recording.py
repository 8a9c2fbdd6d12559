"""The session's LeRobotDataset, with a journal that survives a hard crash.

Every finished episode is first written to ``journal/episode_NNNNNN.npz`` (atomic rename),
then to the LeRobotDataset. Ctrl-C and exceptions finalize the dataset on the way out;
after a hard kill (no finalize) ``open_session_dataset`` rebuilds the dataset from the
journal, so no finished episode is lost either way.
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

import numpy as np

from lerobot_fire.data.features import flag_feature, scalar_feature
from lerobot_fire.data.recorder import EpisodeRecorder
from lerobot_fire.loop.algorithm import Frame

SESSION_FEATURES = {
    "intervention": flag_feature(),  # the human drives (LeRobot's DAgger convention)
    "expert": flag_feature(),  # in D_E: what the fire policy trains BC and D's expert class on
    "discriminator_score": scalar_feature(),  # D(s, a) of the executed action; -1: not scored
    "failure_predicted": flag_feature(),
    "beta": {"dtype": "int64", "shape": (1,), "names": None},
}


def _frames_to_arrays(frames: list[Frame]) -> dict[str, np.ndarray]:
    return {
        "agent_pos": np.stack([f.observation["agent_pos"] for f in frames]).astype(np.float32),
        "environment_state": np.stack([f.observation["environment_state"] for f in frames]).astype(
            np.float32
        ),
        "action": np.stack([f.action for f in frames]).astype(np.float32),
        "reward": np.array([f.reward for f in frames], dtype=np.float32),
        "done": np.array([f.done for f in frames]),
        "success": np.array([f.success for f in frames]),
        "intervention": np.array([f.intervention for f in frames]),
        "expert": np.array([f.expert for f in frames]),
        "discriminator_score": np.array([f.discriminator_score for f in frames], dtype=np.float32),
        "failure_predicted": np.array([f.failure_predicted for f in frames]),
        "beta": np.array([f.beta for f in frames], dtype=np.int64),
    }


class SessionRecorder:
    def __init__(self, recorder: EpisodeRecorder, journal_dir: Path):
        self.recorder = recorder
        self.journal_dir = Path(journal_dir)
        self.journal_dir.mkdir(parents=True, exist_ok=True)

    @property
    def dataset(self):
        return self.recorder.dataset

    @property
    def num_episodes(self) -> int:
        return self.recorder.num_episodes

    def journal_size(self) -> int:
        return len(sorted(self.journal_dir.glob("episode_*.npz")))

    def save_episode(self, frames: list[Frame]) -> None:
        index = self.journal_size()
        arrays = _frames_to_arrays(frames)
        tmp = self.journal_dir / f".episode_{index:06d}.tmp.npz"
        np.savez(tmp, **arrays)
        os.replace(tmp, self.journal_dir / f"episode_{index:06d}.npz")
        self._write(arrays)

    def _write(self, arrays: dict[str, np.ndarray]) -> None:
        rec = self.recorder
        for t in range(len(arrays["action"])):
            obs = {
                "agent_pos": arrays["agent_pos"][t],
                "environment_state": arrays["environment_state"][t],
            }
            rec.add_step(
                obs,
                arrays["action"][t],
                float(arrays["reward"][t]),
                bool(arrays["done"][t]),
                bool(arrays["success"][t]),
                **{k: arrays[k][t] for k in SESSION_FEATURES},
            )
        rec.end_episode()

    def replay_journal(self, start: int) -> int:
        """Write journal episodes ``start..`` into the dataset; returns how many."""
        files = sorted(self.journal_dir.glob("episode_*.npz"))[start:]
        for f in files:
            with np.load(f) as data:
                self._write({k: data[k] for k in data.files})
        return len(files)

    def close(self) -> None:
        self.recorder.close()


def open_session_dataset(
    task: str, repo_id: str, root: Path, journal_dir: Path, resume: bool
) -> SessionRecorder:
    """A new session dataset, or (resume) the existing one, repaired from the journal if needed."""
    root = Path(root)
    if not resume:
        return SessionRecorder(
            EpisodeRecorder.create(task, repo_id, root, extra_features=SESSION_FEATURES),
            journal_dir,
        )
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if not root.exists():
        raise FileNotFoundError(f"--resume=true but there is no session dataset at {root}.")
    try:
        LeRobotDataset(repo_id, root=root)  # loads only if it was finalized
        dataset = LeRobotDataset.resume(repo_id, root=root)
        session = SessionRecorder(EpisodeRecorder(dataset, task), journal_dir)
    except Exception as err:  # a hard kill left unfinished parquet files: rebuild from the journal
        logging.warning(
            "session dataset at %s does not load (%s); rebuilding it from the journal", root, err
        )
        broken = root.with_name(root.name + ".broken")
        shutil.rmtree(broken, ignore_errors=True)
        root.rename(broken)
        session = SessionRecorder(
            EpisodeRecorder.create(task, repo_id, root, extra_features=SESSION_FEATURES),
            journal_dir,
        )
        session.replay_journal(0)
        shutil.rmtree(broken, ignore_errors=True)
        return session
    missing = session.journal_size() - session.num_episodes
    if missing > 0:
        logging.warning("adding %d journaled episodes missing from the dataset", missing)
        session.replay_journal(session.num_episodes)
    return session
