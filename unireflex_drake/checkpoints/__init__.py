"""The shipped Stage I backbone checkpoints (``{kind}.safetensors``) and the script that
regenerates them (``python -m unireflex_drake.checkpoints.regenerate``)."""

from .regenerate import checkpoint_path

__all__ = ["checkpoint_path"]
