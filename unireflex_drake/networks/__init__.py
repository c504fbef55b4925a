"""Torch networks (no pydrake here): the frozen slow backbones and the fast reflex."""

from unireflex_drake.networks.chunk_backbone import (
    ACTION_DIM, LEFT_GRIPPER, LEFT_POSE, RIGHT_GRIPPER, RIGHT_POSE, ChunkBackbone, MlpChunkBackbone)
from unireflex_drake.networks.reflex_gru import (
    LEFT_F_REF, LEFT_PHI_K, LEFT_X_REFLEX, REFLEX_OUTPUT_DIM, REFLEX_SLICES, RIGHT_F_REF,
    RIGHT_PHI_K, RIGHT_X_REFLEX, ReflexGRU)

__all__ = [
    "ACTION_DIM", "LEFT_POSE", "LEFT_GRIPPER", "RIGHT_POSE", "RIGHT_GRIPPER", "ChunkBackbone",
    "MlpChunkBackbone", "REFLEX_OUTPUT_DIM", "REFLEX_SLICES", "LEFT_X_REFLEX", "LEFT_F_REF",
    "LEFT_PHI_K", "RIGHT_X_REFLEX", "RIGHT_F_REF", "RIGHT_PHI_K", "ReflexGRU",
]
