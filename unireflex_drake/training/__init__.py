"""Training (torch + the dataset; no pydrake): Stage I trains the slow backbones."""

from unireflex_drake.training.ema import EMA
from unireflex_drake.training.stage1 import MultiTaskWindows, Stage1Config, Stage1Result, train_stage1

__all__ = ["EMA", "MultiTaskWindows", "Stage1Config", "Stage1Result", "train_stage1"]
