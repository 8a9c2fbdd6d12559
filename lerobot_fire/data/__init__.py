"""LeRobotDataset features of the tasks and a recorder that saves every episode the moment it ends."""

from lerobot_fire.data.features import dataset_features
from lerobot_fire.data.recorder import EpisodeRecorder

__all__ = ["EpisodeRecorder", "dataset_features"]
