"""The Franka Emika Panda arm, authored as SDF from its published parameters (no downloads).

Kinematics: the joint origins of franka_description (equivalently Craig's modified DH table
``PANDA_DH`` below: d1=0.333, d3=0.316, a4=0.0825, a5=-0.0825, d5=0.384, a7=0.088, flange 0.107).
Dynamics: Gaz, Cognetti, Oliva, Robuffo Giordano, De Luca, "Dynamic Identification of the Franka
Emika Panda Robot With Retrieval of Feasible Parameters Using Penalty-Based Optimization",
IEEE RA-L 2019 (mass, centre of mass and inertia about the centre of mass, in the link frame).
Limits: the Panda datasheet (position, velocity, torque).

Geometry is primitive and *visual only*: the arm links carry no collision geometry (self-collision
and arm-object collisions are not simulated; only the tools and task objects collide).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NUM_JOINTS = 7

# Craig (modified) DH: (a_{i-1}, d_i, alpha_{i-1}); joint i rotates about the z of frame i.
PANDA_DH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
)
FLANGE_OFFSET = 0.107  # flange frame: +0.107 m along z of link 7

POSITION_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
POSITION_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
VELOCITY_LIMIT = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
TORQUE_LIMIT = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
# The "ready" posture of franka_ros: elbow up, flange pointing down.
READY_POSITIONS = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])


@dataclass(frozen=True)
class LinkInertia:
    """Mass [kg], centre of mass [m] and inertia about it [kg m²] (Ixx, Iyy, Izz, Ixy, Ixz, Iyz)."""

    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float, float, float, float]


# Gaz et al. 2019, links 0 (base) to 7.
PANDA_INERTIA = (
    LinkInertia(0.629769, (-0.041018, -0.00014, 0.049974),
                (0.00315, 0.00388, 0.004285, 8.2904e-07, 0.00015, 8.2299e-06)),
    LinkInertia(4.970684, (0.003875, 0.002081, -0.04762),
                (0.70337, 0.70661, 0.0091170, -0.00013900, 0.0067720, 0.019169)),
    LinkInertia(0.646926, (-0.003141, -0.02872, 0.003495),
                (0.0079620, 0.028110, 0.025995, -0.0039250, 0.010254, 0.00070400)),
    LinkInertia(3.228604, (0.027518, 0.039252, -0.066502),
                (0.037242, 0.036155, 0.010830, -0.0047610, -0.011396, -0.012805)),
    LinkInertia(3.587895, (-0.05317, 0.104419, 0.027454),
                (0.025853, 0.019552, 0.028323, 0.0077960, -0.0013320, 0.0086410)),
    LinkInertia(1.225946, (-0.011953, 0.041065, -0.038437),
                (0.035549, 0.029474, 0.0086270, -0.0021170, -0.0040370, 0.00022900)),
    LinkInertia(1.666555, (0.060149, -0.014117, -0.010517),
                (0.0019640, 0.0043540, 0.0054330, 0.00010900, -0.0011580, 0.00034100)),
    LinkInertia(0.735522, (0.010517, -0.004252, 0.061597),
                (0.012516, 0.010027, 0.0048150, -0.00042800, -0.0011960, -0.00074100)),
)

# Visual capsules per link: (length along the link's z, radius, z-centre offset).
_LINK_VISUALS = ((0.15, 0.06, 0.075), (0.20, 0.06, -0.1), (0.12, 0.06, 0.0), (0.20, 0.06, -0.08),
                 (0.12, 0.06, 0.0), (0.25, 0.06, -0.13), (0.10, 0.05, 0.0), (0.08, 0.045, 0.05))


def _dh_pose(a: float, d: float, alpha: float) -> str:
    """SDF pose (x y z roll pitch yaw) of RotX(alpha)·TransX(a)·TransZ(d) (joint angle 0)."""
    # RotX(alpha) then translation along the new z: position = (a, -d sin(alpha), d cos(alpha)).
    return f"{a:.17g} {-d * np.sin(alpha):.17g} {d * np.cos(alpha):.17g} {alpha:.17g} 0 0"


def _inertial_sdf(inertia: LinkInertia) -> str:
    ixx, iyy, izz, ixy, ixz, iyz = inertia.inertia
    return (f"<inertial><pose>{' '.join(f'{c:.17g}' for c in inertia.com)} 0 0 0</pose>"
            f"<mass>{inertia.mass}</mass><inertia><ixx>{ixx}</ixx><iyy>{iyy}</iyy><izz>{izz}</izz>"
            f"<ixy>{ixy}</ixy><ixz>{ixz}</ixz><iyz>{iyz}</iyz></inertia></inertial>")


def _visual_sdf(link: int) -> str:
    length, radius, z = _LINK_VISUALS[link]
    return (f"<visual name='visual'><pose>0 0 {z} 0 0 0</pose><geometry><capsule>"
            f"<radius>{radius}</radius><length>{length}</length></capsule></geometry>"
            f"<material><diffuse>0.9 0.9 0.92 1</diffuse></material></visual>")


def panda_arm_sdf(model_name: str = "panda") -> str:
    """SDF text of one Panda arm: links ``panda_link0`` … ``panda_link7``, revolute joints
    ``panda_joint1`` … ``panda_joint7`` with datasheet limits, and a frame ``panda_flange``."""
    links, joints = [], []
    for i in range(NUM_JOINTS + 1):
        pose = "" if i == 0 else (
            f"<pose relative_to='panda_link{i - 1}'>{_dh_pose(*PANDA_DH[i - 1])}</pose>")
        links.append(f"<link name='panda_link{i}'>{pose}{_inertial_sdf(PANDA_INERTIA[i])}"
                     f"{_visual_sdf(i)}</link>")
        if i == 0:
            continue
        j = i - 1
        joints.append(
            f"<joint name='panda_joint{i}' type='revolute'><parent>panda_link{i - 1}</parent>"
            f"<child>panda_link{i}</child><axis><xyz>0 0 1</xyz><limit>"
            f"<lower>{POSITION_LOWER[j]}</lower><upper>{POSITION_UPPER[j]}</upper>"
            f"<effort>{TORQUE_LIMIT[j]}</effort><velocity>{VELOCITY_LIMIT[j]}</velocity>"
            f"</limit><dynamics><damping>0.0</damping></dynamics></axis></joint>")
    flange = (f"<frame name='panda_flange' attached_to='panda_link7'>"
              f"<pose relative_to='panda_link7'>0 0 {FLANGE_OFFSET} 0 0 0</pose></frame>")
    return (f"<?xml version='1.0'?><sdf version='1.9'><model name='{model_name}'>"
            + "".join(links) + "".join(joints) + flange + "</model></sdf>")


def dh_flange_transform(q: np.ndarray) -> np.ndarray:
    """(4, 4) pose of the flange in the arm's base frame from the DH table: an implementation
    independent of the SDF and of Drake, used to check the authored model."""
    def rot_x(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])

    def rot_z(t):
        c, s = np.cos(t), np.sin(t)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])

    def trans(x, y, z):
        T = np.eye(4)
        T[:3, 3] = (x, y, z)
        return T

    T = np.eye(4)
    for (a, d, alpha), theta in zip(PANDA_DH, q):
        T = T @ rot_x(alpha) @ trans(a, 0, 0) @ rot_z(theta) @ trans(0, 0, d)
    return T @ trans(0, 0, FLANGE_OFFSET)
