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
from ..tasks.wipe_incline import BOARD, WIPER
from .labels import intent_labels, virtual_stiffness
from .master import MasterTrajectory, sample_master, wipe_incline_script

PHASE_I, PHASE_II, RETREAT = 1, 2, 3


@dataclass
class Demonstration:
    """One logged demonstration, every signal at the fast rate (N samples).

    ``x_master``, ``x_slave``: (N, 9) TCP poses; ``wrench``: arm → (N, 6) compensated wrist
    wrench ``[τ; f]``; ``state``: arm → (N, 14); ``keypoints``: (N, 3K) noisy; ``phase``: (N,)
    1 = Phase I, 2 = Phase II (contact), 3 = retreat; ``labels``: see ``intent_labels``;
    ``board_normal``: (3,); ``held_weight``: (3,) weight of the wiper [N] (in the wrist reading
    while it is held).
    """

    times: np.ndarray
    x_master: np.ndarray
    x_slave: np.ndarray
    wrench: dict[str, np.ndarray]
    state: dict[str, np.ndarray]
    keypoints: np.ndarray
    segment: np.ndarray
    phase: np.ndarray
    grasped: np.ndarray
    labels: dict[str, np.ndarray]
    board_normal: np.ndarray
    held_weight: np.ndarray
    incline_rad: float

    def contact_normal_force(self) -> np.ndarray:
        """(N,) normal force the board exerts on the pad, from the wrist sensor [N]."""
        f = self.wrench["right"][:, 3:] - self.grasped[:, None] * self.held_weight
        return f @ self.board_normal

    def intent_normal_force(self) -> np.ndarray:
        """(N,) the F_intent label's normal push into the board, minus the held weight [N]."""
        F = self.labels["F_intent"] + self.grasped[:, None] * self.held_weight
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
            for name in ("right.tcp_pose", "left.wrench", "right.wrench", "left.state",
                         "right.state", "keypoints")}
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
    return _assemble(scenario, station, master, logs, context, right_plant, right_tcp, t_grasp)


def _assemble(scenario, station, master: MasterTrajectory, logs, context, plant, tcp,
              t_grasp) -> Demonstration:
    """Turns the loggers into arrays on a common time base and computes the labels."""
    data = {name: log.FindLog(context) for name, log in logs.items()}
    times = data["right.state"].sample_times()
    n = len(times)
    arrays = {name: d.data().T[:n] for name, d in data.items()}
    plant_context = plant.CreateDefaultContext()
    world = plant.world_frame()
    x_master = np.empty((n, 9))
    K_virtual = np.empty((n, 3, 3))
    stiffness = np.asarray(scenario.station.pd_stiffness, float)
    for i, t in enumerate(times):
        plant.SetPositions(plant_context, master.q_trajectory.value(t).ravel())
        X = tcp.CalcPoseInWorld(plant_context).GetAsMatrix4()
        x_master[i] = np.concatenate([X[:3, 3], X[:3, 0], X[:3, 1]])
        plant.SetPositions(plant_context, arrays["right.state"][i, :7])
        J_v = plant.CalcJacobianTranslationalVelocity(
            plant_context, JacobianWrtVariable.kQDot, tcp, np.zeros(3), world, world)
        K_virtual[i] = virtual_stiffness(J_v, stiffness)
    x_slave = arrays["right.tcp_pose"]
    labels = intent_labels(x_master[:, :3], x_slave[:, :3], K_virtual, scenario.teleop.label_mode,
                           scenario.teleop.label_epsilon)
    labels["K_virtual"] = K_virtual
    segment = np.array([master.segment[min(np.searchsorted(master.times, t), len(master.times) - 1)]
                        for t in times])
    layout = station.layout
    board_normal = layout.object(BOARD).X_WO.rotation().matrix()[:, 2]
    wiper_mass = station.plant.GetBodyByName(WIPER).default_mass()
    demo = Demonstration(
        times=times, x_master=x_master, x_slave=x_slave,
        wrench={arm: arrays[f"{arm}.wrench"] for arm in ARMS},
        state={arm: arrays[f"{arm}.state"] for arm in ARMS}, keypoints=arrays["keypoints"],
        segment=segment, phase=np.full(n, PHASE_I), grasped=(times >= t_grasp).astype(float),
        labels=labels, board_normal=board_normal,
        held_weight=wiper_mass * np.array([0.0, 0.0, -9.81]),
        incline_rad=layout.info["incline_rad"])
    measured = demo.contact_normal_force()
    in_contact_segment = np.isin(segment, ["approach", "pass"])
    started = np.nonzero(in_contact_segment & (measured > scenario.teleop.contact_threshold))[0]
    if len(started):
        demo.phase[started[0]:] = PHASE_II
    demo.phase[segment == "retreat"] = RETREAT
    return demo
