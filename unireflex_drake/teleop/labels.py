"""Force-intent and stiffness labels from a teleoperation log (paper §4.1, Eq. 1–3).

Quasi-static slave tracking τ_s = K_p(q_m − q_s) + K_d(q̇_m − q̇_s) + G(q_s) gives
τ_e ≈ K_p(q_m − q_s); mapped to the TCP this is F_intent ≈ K_virtual·Δx with Δx = x_m − x_s and
K_virtual = (J_v K_p⁻¹ J_vᵀ)⁻¹ the Cartesian stiffness of the joint servo seen at the TCP under a
pure force. F_intent is the force the operator means the robot to exert on the environment.
"""

from __future__ import annotations

import numpy as np


def virtual_stiffness(J_v: np.ndarray, joint_stiffness: np.ndarray) -> np.ndarray:
    """(3, 3) K_virtual = (J_v K_p⁻¹ J_vᵀ)⁻¹ from the TCP's (3, 7) translational Jacobian."""
    compliance = (J_v / np.asarray(joint_stiffness, float)) @ J_v.T
    return np.linalg.inv(compliance)


def intent_labels(p_master: np.ndarray, p_slave: np.ndarray, K_virtual: np.ndarray,
                  mode: str = "diagonal", epsilon: float = 0.05) -> dict[str, np.ndarray]:
    """Labels per sample from master/slave TCP positions (N, 3) and K_virtual (N, 3, 3):
    ``delta_x`` (N, 3) = x_m − x_s; ``F_intent`` (N, 3) = K_virtual Δx; ``n`` (N, 3) = Δx/‖Δx‖
    (unit; zero where Δx = 0); ``K_label`` (N, 3, 3) = diag(|n|) + εI (mode "diagonal", Eq. 3)
    or n nᵀ + εI (mode "outer")."""
    delta_x = np.asarray(p_master, float) - np.asarray(p_slave, float)
    F_intent = np.einsum("nij,nj->ni", K_virtual, delta_x)
    norm = np.linalg.norm(delta_x, axis=1, keepdims=True)
    n = np.divide(delta_x, norm, out=np.zeros_like(delta_x), where=norm > 0)
    eye = np.eye(3)[None]
    if mode == "diagonal":
        K_label = np.abs(n)[:, :, None] * eye + epsilon * eye
    elif mode == "outer":
        K_label = n[:, :, None] * n[:, None, :] + epsilon * eye
    else:
        raise ValueError(f"label mode must be 'diagonal' or 'outer', got {mode!r}")
    return {"delta_x": delta_x, "F_intent": F_intent, "n": n, "K_label": K_label}
