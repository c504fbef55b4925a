"""The four UniReflex blocks as Drake LeafSystems (one per file)."""

from .chunk_policy import ChunkPolicy
from .contact_gate import ContactGate, ContactGateParams
from .gru_reflex import GruReflex
from .variable_impedance_controller import VariableImpedanceController, VicParams

__all__ = ["ChunkPolicy", "ContactGate", "ContactGateParams", "GruReflex",
           "VariableImpedanceController", "VicParams"]
