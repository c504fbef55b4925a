"""The four UniReflex blocks as Drake LeafSystems (one per file)."""

from .chunk_policy import ChunkPolicy
from .contact_gate import ContactGate, ContactGateParams
from .energy_tank import EnergyTankConfig
from .faults import FaultConfig, ReflexOutputFault, WrenchFault
from .gru_reflex import GruReflex
from .policy_overrun import OverrunChunkPolicy
from .safety_limits import SafetyLimits
from .variable_impedance_controller import VariableImpedanceController, VicParams

__all__ = ["ChunkPolicy", "ContactGate", "ContactGateParams", "EnergyTankConfig", "FaultConfig",
           "GruReflex", "OverrunChunkPolicy", "ReflexOutputFault", "SafetyLimits",
           "VariableImpedanceController", "VicParams", "WrenchFault"]
