"""The shipped Stage I backbone checkpoints (``{kind}.safetensors``) and the script that
regenerates them (``python -m unireflex_drake.checkpoints.regenerate``)."""

from pathlib import Path

HERE = Path(__file__).parent


def checkpoint_path(kind: str) -> Path:
    """Where the shipped checkpoint of backbone `kind` (dp, flow, wam) lives."""
    return HERE / f"{kind}.safetensors"


__all__ = ["checkpoint_path"]
