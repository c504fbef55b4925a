"""Contact-rich bimanual tasks: each turns its scenario config and a seed into a TaskLayout."""

from .layout import FreeObject, GraspSpec, Keypoint, TaskLayout
from .wipe_incline import WipeInclineConfig, make_wipe_incline_layout

__all__ = ["FreeObject", "GraspSpec", "Keypoint", "TaskLayout", "WipeInclineConfig",
           "make_wipe_incline_layout"]
