"""A small set of scripted PushingXY demonstrations, shared by the tests that train on data."""

import pytest


@pytest.fixture(scope="session")
def pushing_demos(tmp_path_factory) -> dict:
    from lerobot_fire.cli.collect import CollectConfig, collect
    from lerobot_fire.cli.common import DatasetArgs
    from lerobot_fire.experts import ExpertConfig

    out = tmp_path_factory.mktemp("pushing_demos")
    cfg = CollectConfig(
        dataset=DatasetArgs(repo_id="local/pushing_demos", root=str(out / "dataset")),
        expert=ExpertConfig(noise=0.0),
        num_episodes=6,
        seed=100,
        output_dir=str(out),
    )
    collect(cfg, progress=False)
    return {"repo_id": "local/pushing_demos", "root": out / "dataset"}
