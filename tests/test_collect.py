"""Recording expert demonstrations into a LeRobotDataset that LeRobot loads back offline."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_fire.cli.collect import CollectConfig, collect
from lerobot_fire.cli.common import DatasetArgs, TaskEnvArgs
from lerobot_fire.data import EpisodeRecorder
from lerobot_fire.envs import task_spec
from lerobot_fire.experts import ExpertConfig

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(autouse=True)
def offline(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


def load(repo_id: str, root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=root)


def test_collect_writes_a_dataset_lerobot_loads(tmp_path):
    cfg = CollectConfig(
        env=TaskEnvArgs(task="PickAndPlaceXY-v0"),
        dataset=DatasetArgs(repo_id="local/pnp", root=str(tmp_path / "ds")),
        expert=ExpertConfig(noise=1.0),
        num_episodes=2,
        seed=3,
        output_dir=str(tmp_path / "run"),
    )
    recorder, results = collect(cfg, progress=False)
    assert sum(r.recorded for r in results) == 2
    ds = load("local/pnp", tmp_path / "ds")
    spec = task_spec("PickAndPlaceXY-v0")
    assert ds.num_episodes == 2
    assert ds.fps == 10
    assert ds.features["observation.state"]["shape"] == (3,)
    assert ds.features["observation.environment_state"]["shape"] == (4,)
    assert ds.features["action"]["shape"] == (3,)
    frames = [ds[i] for i in range(len(ds))]
    assert {f["task"] for f in frames} == {spec.instruction}
    episodes = np.array([int(f["episode_index"]) for f in frames])
    done = np.array([bool(f["next.done"]) for f in frames])
    success = np.array([bool(f["next.success"]) for f in frames])
    reward = np.array([float(f["next.reward"]) for f in frames])
    # Each episode ends exactly once, at its last frame, and with success (failed attempts are dropped).
    last = np.r_[episodes[1:] != episodes[:-1], True]
    np.testing.assert_array_equal(done, last)
    assert success[last].all()
    np.testing.assert_array_equal(reward, success.astype(float))
    actions = np.stack([f["action"].numpy() for f in frames])
    assert np.all(np.abs(actions) <= 1.0)
    assert (tmp_path / "run" / "collect.json").exists()


def test_collect_is_reproducible(tmp_path):
    def run(name):
        cfg = CollectConfig(
            dataset=DatasetArgs(repo_id="local/p", root=str(tmp_path / name)),
            num_episodes=1,
            seed=7,
            output_dir=str(tmp_path / f"{name}_run"),
        )
        collect(cfg, progress=False)
        ds = load("local/p", tmp_path / name)
        return np.stack([ds[i]["action"].numpy() for i in range(len(ds))])

    np.testing.assert_array_equal(run("a"), run("b"))


def test_interrupted_recording_keeps_saved_episodes(tmp_path):
    import gymnasium as gym

    from lerobot_fire.data.demonstrations import run_expert_episode
    from lerobot_fire.experts import make_expert

    env = gym.make("lerobot_fire/PushingXY-v0")
    expert = make_expert(env, ExpertConfig(noise=0.0), seed=0)
    recorder = EpisodeRecorder.create("PushingXY-v0", "local/cut", tmp_path / "ds")
    run_expert_episode(env, expert, 0, on_step=lambda *s: recorder.add_step(*s))
    recorder.end_episode()
    with pytest.raises(KeyboardInterrupt):
        with recorder:

            def interrupt(*step):
                recorder.add_step(*step)
                if recorder._frames_in_episode == 5:
                    raise KeyboardInterrupt

            run_expert_episode(env, expert, 1, on_step=interrupt)
    env.close()
    ds = load("local/cut", tmp_path / "ds")
    assert ds.num_episodes == 1
    assert bool(ds[len(ds) - 1]["next.done"])


def test_bad_collect_settings_say_what_to_fix(tmp_path):
    with pytest.raises(
        ValueError, match="Known tasks: PushingXY-v0, PickAndPlaceXY-v0, PickAndPlace6Dof-v0"
    ):
        TaskEnvArgs(task="Stacking-v0")
    with pytest.raises(ValueError, match="num_episodes"):
        CollectConfig(num_episodes=0)
    with pytest.raises(ValueError, match="noise"):
        ExpertConfig(noise=-1)
    (tmp_path / "exists").mkdir()
    with pytest.raises(FileExistsError, match="dataset.root"):
        EpisodeRecorder.create("PushingXY-v0", "local/x", tmp_path / "exists")


def test_console_script_with_lerobot_style_flags(tmp_path):
    exe = Path(sys.executable).with_name("lerobot-fire-collect")
    root = tmp_path / "ds"
    result = subprocess.run(
        [
            str(exe),
            "--env.task=PushingXY-v0",
            "--num_episodes=2",
            "--seed=11",
            "--dataset.repo_id=local/cli",
            f"--dataset.root={root}",
            "--expert.noise=0",
            f"--output_dir={tmp_path / 'run'}",
        ],
        capture_output=True,
        text=True,
        env={**os.environ, "HF_HUB_OFFLINE": "1"},
        timeout=120,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "Recorded 2 episodes" in result.stdout
    assert "demos PushingXY-v0" in result.stderr  # the tqdm bar
    assert load("local/cli", root).num_episodes == 2
