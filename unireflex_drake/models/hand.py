"""The tool on each arm: a Franka-Hand-sized parallel gripper body welded to the flange.

The weld between link 7 and this body is the wrist force/torque sensor (its reaction force).
The fingers are not actuated: a grasp is a weld *constraint* between the hand and the object,
switched on and off at run time (see ``BimanualStation.set_grasp``). This is a simplification of a
friction grasp, chosen because it holds under wiping forces; the fingertip block still collides
(it is what presses in a bare-hand contact), except with the object the hand is meant to grasp.
"""

from __future__ import annotations

import numpy as np

from .sdf import ContactMaterial, box_collision_sdf, box_inertia_sdf, box_visual_sdf, model_sdf

HAND_MASS = 0.73  # [kg], Franka Hand datasheet
HAND_BOX = (0.06, 0.20, 0.07)  # palm (x, y, z) [m], from the flange along z
HAND_COM = np.array([0.0, 0.0, 0.035])  # [m] in the hand (= flange) frame
TCP_OFFSET = 0.1034  # [m] flange → tool centre point along z (Franka Hand)
FINGERTIP_BOX = (0.02, 0.06, 0.02)  # collision block centred at the TCP
FINGERTIP_MATERIAL = ContactMaterial(compliant=True, hydroelastic_modulus=1e6)


def hand_sdf(model_name: str) -> str:
    """SDF of the hand: link ``hand`` (frame = flange) and frame ``tcp``."""
    body = (box_inertia_sdf(HAND_MASS, HAND_BOX, HAND_COM)
            + box_visual_sdf("palm", HAND_BOX, HAND_COM, (0.2, 0.2, 0.22, 1))
            + box_visual_sdf("finger_left", (0.02, 0.015, 0.05), (0, 0.03, 0.09), (0.3, 0.3, 0.3, 1))
            + box_visual_sdf("finger_right", (0.02, 0.015, 0.05), (0, -0.03, 0.09), (0.3, 0.3, 0.3, 1))
            + box_collision_sdf("fingertips", FINGERTIP_BOX, (0, 0, TCP_OFFSET), FINGERTIP_MATERIAL))
    tcp = (f"<frame name='tcp' attached_to='hand'><pose relative_to='hand'>0 0 {TCP_OFFSET} 0 0 0"
           f"</pose></frame>")
    return model_sdf(model_name, "hand", body, tcp)
