"""Run one simulated bilateral-teleoperation demonstration of Wipe (Incline) and label it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from tqdm import tqdm

from ..models.arm_plant import make_arm_control_plant
from ..station.bimanual_station import ARMS, MakeBimanualStation, arm_base_pose
from ..pose import pose_from_transform
from ..tasks.wipe_incline import BOARD, WIPER
from .labels import intent_labels, virtual_stiffness
from .master import MasterTrajectory, sample_master, wipe_incline_script

PHASE_I, PHASE_II, RETREAT = 1, 2, 3


# The arrays of one episode, all at the fast rate with N samples; the second axis of the
# per-arm arrays is the arm, in ARMS order (left, right).
EPISODE_FIELDS = {
    "time": (),  # (N,) [s]
    "x_master": (2, 9),  # master TCP poses (pose.py layout)
    "x_slave": (2, 9),  # slave (robot) TCP poses
    "wrench": (2, 6),  # compensated wrist wrenches [τ; f], world frame
    "state": (2, 14),  # proprioception [q; v]
    "gripper": (2,),  # 1 while the arm's grasp is closed
    "keypoints": None,  # (N, 3K) noisy object keypoints
    "phase": (),  # 1 = Phase I, 2 = Phase II (contact), 3 = retreat
    "delta_x": (2, 3),  # labels: x_m − x_s
    "F_intent": (2, 3),  # K_virtual Δx [N]
    "n": (2, 3),  # Δx/‖Δx‖
    "K_label": (2, 3, 3),  # diag(|n|) + εI (or n nᵀ + εI)
    "K_virtual": (2, 3, 3),  # Cartesian stiffness of the joint servo [N/m]
}
RIGHT = ARMS.index("right")


@dataclass
class Demonstration:
    """One logged demonstration: ``arrays`` holds EPISODE_FIELDS; ``segment`` (N,) names the
    master script segment of each sample; ``board_normal`` (3,) and ``held_weight`` (3,) [N]
    (the wiper's weight, in the right wrist reading while held); ``incline_rad``."""

    arrays: dict[str, np.ndarray]
    segment: np.ndarray
    board_normal: np.ndarray
    held_weight: np.ndarray
    incline_rad: float

    @property
    def times(self) -> np.ndarray:
        return self.arrays["time"]

    @property
    def phase(self) -> np.ndarray:
        return self.arrays["phase"]

    def contact_normal_force(self) -> np.ndarray:
        """(N,) normal force the board exerts on the pad, from the wrist sensor [N]."""
        grasped = self.arrays["gripper"][:, RIGHT, None]
        f = self.arrays["wrench"][:, RIGHT, 3:] - grasped * self.held_weight
        return f @ self.board_normal

    def intent_normal_force(self) -> np.ndarray:
        """(N,) the F_intent label's normal push into the board, minus the held weight [N]."""
        grasped = self.arrays["gripper"][:, RIGHT, None]
        F = self.arrays["F_intent"][:, RIGHT] + grasped * self.held_weight
        return -F @ self.board_normal

    def summary(self) -> dict:
        measured, intent = self.contact_normal_force(), self.intent_normal_force()
        phase2 = self.phase == PHASE_II
        dt = float(np.median(np.diff(self.times)))
        contact = measured > 1.0
        return {
            "duration_s": float(self.times[-1]),
            "incline_deg": float(np.rad2deg(self.incline_rad)),
            "phase_I_s": float(dt * np.count_nonzero(self.phase == PHASE_I)),
            "phase_II_s": float(dt * np.count_nonzero(phase2)),
            "max_normal_force_N": float(measured.max()),
            "mean_phase_II_normal_force_N": float(measured[phase2].mean()) if phase2.any() else 0.0,
            "contact_fraction_phase_II": float(contact[phase2].mean()) if phase2.any() else 0.0,
            "contact_fraction_total": float(contact.mean()),
            "intent_vs_measured_correlation_phase_II": (
                float(np.corrcoef(measured[phase2], intent[phase2])[0, 1])
                if np.count_nonzero(phase2) > 2 else float("nan")),
        }


def run_wipe_incline_demonstration(scenario, progress: bool = True) -> Demonstration:
    """Builds the station, scripts the master, simulates the PD slave, logs and labels."""
    cfg = scenario.teleop
    station_cfg = scenario.station
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeBimanualStation(scenario, joint_pd=True))
    layout = station.layout

    # 1. The master: a TCP script for the right arm, turned into a joint trajectory by IK.
    right_plant, right_tcp = make_arm_control_plant(arm_base_pose(station_cfg, "right"))
    X_start, segments = wipe_incline_script(layout, scenario.wipe_incline, cfg)
    master = sample_master(X_start, segments, right_plant, right_tcp,
                           station.initial_positions["right"], cfg.sample_period)

    # 2. The slaves: the plant's joint PD tracks the master (right) or holds (left), on top of
    #    gravity compensation computed from each arm's control model.
    source = builder.AddNamedSystem("master", TrajectorySource(master.q_trajectory, 1))
    builder.Connect(source.get_output_port(), station.GetInputPort("right.desired_state"))
    hold = builder.AddNamedSystem("left_hold", ConstantVectorSource(
        np.concatenate([station.initial_positions["left"], np.zeros(7)])))
    builder.Connect(hold.get_output_port(), station.GetInputPort("left.desired_state"))
    control_plants = []  # InverseDynamics keeps a reference: they must outlive the simulation
    for arm in ARMS:
        control_plants.append(make_arm_control_plant(arm_base_pose(station_cfg, arm))[0])
        gravity = builder.AddNamedSystem(f"{arm}_gravity_compensation", InverseDynamics(
            control_plants[-1], InverseDynamics.InverseDynamicsMode.kGravityCompensation))
        builder.Connect(station.GetOutputPort(f"{arm}.state"), gravity.get_input_port(0))
        builder.Connect(gravity.get_output_port(0), station.GetInputPort(f"{arm}.actuation"))

    # 3. Loggers at the fast rate.
    period = cfg.log_period
    logs = {name: LogVectorOutput(station.GetOutputPort(name), builder, period)
            for name in [f"{arm}.{port}" for arm in ARMS for port in ("tcp_pose", "wrench", "state")]
            + ["keypoints"]}
    diagram = builder.Build()

    # 4. Simulate: the grasp closes in the middle of the dwell at the handle.
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(scenario.seed))
    station.initialize_grasps(context)
    t_grasp = 0.5 * (master.segment_start("grasp") + master.segment_end("grasp"))
    t_end = float(master.times[-1])
    simulator.Initialize()
    bar = tqdm(total=round(t_end, 3), unit="sim s", disable=not progress, desc="teleop demo",
               bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}<{remaining}]")
    t = 0.0
    while t < t_end - 1e-9:
        t_next = min(t_end, t + 0.1)
        if t < t_grasp <= t_next:
            simulator.AdvanceTo(t_grasp)
            station.set_grasp(context, "right", WIPER, True)
        simulator.AdvanceTo(t_next)
        bar.update(t_next - t)
        t = t_next
    bar.close()
    return _assemble(scenario, station, master, logs, context, t_grasp)


def _assemble(scenario, station, master: MasterTrajectory, logs, context, t_grasp) -> Demonstration:
    """Turns the loggers into EPISODE_FIELDS arrays and computes the labels of both arms (the
    left arm's master holds still: its labels are the forces it holds the board with)."""
    data = {name: log.FindLog(context) for name, log in logs.items()}
    times = data["right.state"].sample_times()
    n = len(times)
    arrays = {"time": times}
    for field, port in (("x_slave", "tcp_pose"), ("wrench", "wrench"), ("state", "state")):
        arrays[field] = np.stack([data[f"{arm}.{port}"].data().T[:n] for arm in ARMS], axis=1)
    arrays["keypoints"] = data["keypoints"].data().T[:n]
    stiffness = np.asarray(scenario.station.pd_stiffness, float)
    arrays["x_master"] = np.empty((n, 2, 9))
    arrays["K_virtual"] = np.empty((n, 2, 3, 3))
    for a, arm in enumerate(ARMS):
        plant, tcp = make_arm_control_plant(arm_base_pose(scenario.station, arm))
        plant_context = plant.CreateDefaultContext()
        world = plant.world_frame()
        for i, t in enumerate(times):
            q_master = (master.q_trajectory.value(t).ravel() if arm == "right"
                        else station.initial_positions["left"])
            plant.SetPositions(plant_context, q_master)
            arrays["x_master"][i, a] = pose_from_transform(tcp.CalcPoseInWorld(plant_context))
            plant.SetPositions(plant_context, arrays["state"][i, a, :7])
            J_v = plant.CalcJacobianTranslationalVelocity(
                plant_context, JacobianWrtVariable.kQDot, tcp, np.zeros(3), world, world)
            arrays["K_virtual"][i, a] = virtual_stiffness(J_v, stiffness)
    labels = intent_labels(arrays["x_master"][..., :3].reshape(-1, 3),
                           arrays["x_slave"][..., :3].reshape(-1, 3),
                           arrays["K_virtual"].reshape(-1, 3, 3), scenario.teleop.label_mode,
                           scenario.teleop.label_epsilon)
    for name, value in labels.items():
        arrays[name] = value.reshape((n, 2) + value.shape[1:])
    grasped = {"left": np.ones(n), "right": (times >= t_grasp).astype(float)}
    arrays["gripper"] = np.stack([grasped[arm] for arm in ARMS], axis=1)
    segment = np.array([master.segment[min(np.searchsorted(master.times, t), len(master.times) - 1)]
                        for t in times])
    layout = station.layout
    demo = Demonstration(
        arrays=arrays, segment=segment,
        board_normal=layout.object(BOARD).X_WO.rotation().matrix()[:, 2],
        held_weight=station.plant.GetBodyByName(WIPER).default_mass() * np.array([0.0, 0.0, -9.81]),
        incline_rad=layout.info["incline_rad"])
    arrays["phase"] = np.full(n, PHASE_I)
    measured = demo.contact_normal_force()
    in_contact_segment = np.isin(segment, ["approach", "pass"])
    started = np.nonzero(in_contact_segment & (measured > scenario.teleop.contact_threshold))[0]
    if len(started):
        arrays["phase"][started[0]:] = PHASE_II
    arrays["phase"][segment == "retreat"] = RETREAT
    return demo
