"""Torch networks (no pydrake here): the frozen slow backbones, the force-aware baselines and
the fast reflex."""

from unireflex_drake.networks.checkpoint import (
    CheckpointError, load_checkpoint, load_into, read_checkpoint, save_checkpoint)
from unireflex_drake.networks.chunk_backbone import (
    ACTION_DIM, LEFT_GRIPPER, LEFT_POSE, RIGHT_GRIPPER, RIGHT_POSE, ChunkBackbone, MlpChunkBackbone)
from unireflex_drake.networks.conditioning import (
    MAX_KEYPOINTS, OBS_DIM, PROPRIO_DIM, TASK_NAMES, pad_observation, task_index)
from unireflex_drake.networks.diffusion_unet import DiffusionUnetBackbone, DiffusionUnetConfig
from unireflex_drake.networks.flow_expert import FlowExpertBackbone, FlowExpertConfig
from unireflex_drake.networks.force_aware import (
    FORCE_SIGNALS, ForceAwareConfig, ForceVlaBackbone, TaVlaBackbone, force_input)
from unireflex_drake.networks.generative_backbone import BackboneConfig, GenerativeBackbone
from unireflex_drake.networks.latent_hook import LatentHook
from unireflex_drake.networks.reflex_feedback import FEEDBACK, FEEDBACK_DIM
from unireflex_drake.networks.reflex_gru import (
    LEFT_DELTA_X, LEFT_F_REF, LEFT_PHI_K, REFLEX_OUTPUT_DIM, REFLEX_SLICES, RIGHT_DELTA_X,
    RIGHT_F_REF, RIGHT_PHI_K, ReflexGRU)
from unireflex_drake.networks.reactive_diffusion import (
    ReactiveDiffusionBackbone, ReactiveDiffusionConfig)
from unireflex_drake.networks.registry import BACKBONES, make_backbone, make_config
from unireflex_drake.networks.world_action import WorldActionBackbone, WorldActionConfig

__all__ = [
    "ACTION_DIM", "LEFT_POSE", "LEFT_GRIPPER", "RIGHT_POSE", "RIGHT_GRIPPER", "ChunkBackbone",
    "MlpChunkBackbone", "REFLEX_OUTPUT_DIM", "REFLEX_SLICES", "LEFT_DELTA_X", "LEFT_F_REF",
    "LEFT_PHI_K", "RIGHT_DELTA_X", "RIGHT_F_REF", "RIGHT_PHI_K", "ReflexGRU", "FEEDBACK",
    "FEEDBACK_DIM",
    "MAX_KEYPOINTS", "OBS_DIM", "PROPRIO_DIM", "TASK_NAMES", "pad_observation", "task_index",
    "BackboneConfig", "GenerativeBackbone", "DiffusionUnetBackbone", "DiffusionUnetConfig",
    "FlowExpertBackbone", "FlowExpertConfig", "WorldActionBackbone", "WorldActionConfig",
    "FORCE_SIGNALS", "ForceAwareConfig", "ForceVlaBackbone", "TaVlaBackbone", "force_input",
    "ReactiveDiffusionBackbone", "ReactiveDiffusionConfig", "BACKBONES", "make_backbone", "make_config", "LatentHook", "CheckpointError",
    "save_checkpoint", "load_checkpoint", "load_into", "read_checkpoint",
]
