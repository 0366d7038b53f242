"""CoFineLLM fine-tuning (paper §3.2, Algorithm 2) and the UA / UI baselines (§4.1)."""

from cofine.envs import FAMILIES  # the mission families of the data layer, re-exported
from cofine.training.config import TrainConfig, load_train_config, validate
from cofine.training.loop import train
from cofine.training.losses import METHODS, CoFineLoss, ConfTrLoss, CrossEntropy, make_loss

__all__ = [
    "FAMILIES",
    "METHODS",
    "CoFineLoss",
    "ConfTrLoss",
    "CrossEntropy",
    "TrainConfig",
    "load_train_config",
    "make_loss",
    "train",
    "validate",
]
