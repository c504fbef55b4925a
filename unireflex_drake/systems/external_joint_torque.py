"""An arm's external joint torque from its wrist wrench: τ_ext = J(q)ᵀ·W."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from ..kernels.serial_chain import serial_chain, tool_kinematics
from ..models.arm_plant import make_arm_control_plant


def flange_chain(X_WBase: RigidTransform) -> np.ndarray:
    """The packed serial chain (``kernels.serial_chain``) of the arm based at X_WBase, to its
    flange point (the hand's origin, where the wrist F/T sensor reports its wrench)."""
    plant, tcp = make_arm_control_plant(X_WBase)
    return serial_chain(plant, tcp.body().body_frame()).packed()


def external_joint_torque(chain: np.ndarray, q: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    """(7,) τ_ext = J(q)ᵀ·W: the joint torques that the wrench W = [τ(3); f(3)] (world frame,
    about the flange point) exerts on the arm of `chain` (``flange_chain``) at positions q."""
    _, _, J = tool_kinematics(chain, np.asarray(q, float))  # (6, 7), [ω; v] of the flange
    return J.T @ np.asarray(wrench, float)


class ExternalJointTorque(LeafSystem):
    """τ_ext of one arm from its state and wrist wrench (``external_joint_torque``): what its
    joint torque sensors read once the arm's own dynamics are taken out.

    .. pydrake_system::

        name: ExternalJointTorque
        input_ports:
        - state
        - wrench
        output_ports:
        - torque

    state (14) [q; v], wrench (6) [τ; f] world frame about the flange point, torque (7).
    """

    def __init__(self, X_WBase: RigidTransform, name: str = "external_joint_torque"):
        super().__init__()
        self.set_name(name)
        self._chain = flange_chain(X_WBase)
        self._state = self.DeclareVectorInputPort("state", 14)
        self._wrench = self.DeclareVectorInputPort("wrench", 6)
        self.DeclareVectorOutputPort("torque", 7, self._calc,
                                     {self._state.ticket(), self._wrench.ticket()})

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(external_joint_torque(self._chain, self._state.Eval(context)[:7],
                                                   self._wrench.Eval(context)))
