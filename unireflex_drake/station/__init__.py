"""The simulated bimanual cell (MakeBimanualStation) and its sensors and task physics."""

from .bimanual_station import ARMS, BimanualStation, MakeBimanualStation, StationConfig

__all__ = ["ARMS", "BimanualStation", "MakeBimanualStation", "StationConfig"]
