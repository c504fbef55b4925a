"""Closed-loop rollout of a UniReflex diagram, with the policy's gripper commands acting on the
station's grasp constraints.

A grasp is a constraint in the plant's Context (``BimanualStation.set_grasp``), which no system
may change from inside the diagram; so the rollout advances the simulator in short slices and,
between slices, closes a grasp when its arm's ``gripper_target`` is above 0.5 *and* the hand is
at the grasp pose (within `grasp_tolerance`), and opens it when the command drops below 0.5.
"""

import numpy as np
from pydrake.systems.analysis import Simulator
from tqdm import tqdm

from .pose import POSITION, ROTATION_6D, rotation_error, rotation_from_6d


def grasp_pose_error(station, context, arm: str, object_name: str) -> tuple[float, float]:
    """(position error [m], rotation error [rad]) of `arm`'s TCP from its grasp pose on the
    object, both measured in the current state (`context`: root)."""
    grasp = station.layout.grasp(arm, object_name)
    plant = station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    X_WO = plant.EvalBodyPoseInWorld(plant_context, station.object_bodies[object_name])
    X_WTcp_grasp = X_WO @ grasp.X_TcpObject.inverse()
    tcp = station.GetOutputPort(f"{arm}.tcp_pose").Eval(station.GetMyContextFromRoot(context))
    rotation = rotation_error(X_WTcp_grasp.rotation().matrix(), rotation_from_6d(tcp[ROTATION_6D]))
    return (float(np.linalg.norm(tcp[POSITION] - X_WTcp_grasp.translation())),
            float(np.linalg.norm(rotation)))


def update_grasps(diagram, context, grasp_tolerance=(0.01, 0.1)) -> list[str]:
    """Applies the gripper commands to the grasps once; returns what changed (for the log)."""
    station = diagram.GetSubsystemByName("station")
    events = []
    for g in station.layout.grasps:
        command = diagram.GetOutputPort(f"{g.arm}.gripper_target").Eval(context)[0] > 0.5
        held = station.is_grasped(context, g.arm, g.object_name)
        if command and not held:
            dp, dr = grasp_pose_error(station, context, g.arm, g.object_name)
            if dp <= grasp_tolerance[0] and dr <= grasp_tolerance[1]:
                station.set_grasp(context, g.arm, g.object_name, True)
                events.append(f"t={context.get_time():.3f} {g.arm} grasps {g.object_name}")
        elif not command and held:
            station.set_grasp(context, g.arm, g.object_name, False)
            events.append(f"t={context.get_time():.3f} {g.arm} releases {g.object_name}")
    return events


def run_rollout(diagram, duration: float, check_period: float = 0.01, progress: bool = False,
                grasp_tolerance=(0.01, 0.1)) -> tuple[Simulator, list[str]]:
    """Simulates `diagram` (from ``MakeUniReflexDiagram``) for `duration` seconds from its
    default state, grasps at their layout's start status; returns the simulator (its context
    holds the final state and every logger) and the grasp events."""
    simulator, events, _ = record_rollout(diagram, duration, (), check_period, progress,
                                          grasp_tolerance)
    return simulator, events


def record_rollout(diagram, duration: float, ports=(), check_period: float = 0.01,
                   progress: bool = False, grasp_tolerance=(0.01, 0.1)
                   ) -> tuple[Simulator, list[str], dict[str, np.ndarray]]:
    """``run_rollout`` that also samples the diagram's output `ports` and the grasp status at
    every check: arrays ``time`` (N,), each port (N, size) and ``gripper`` (N, 2) (1 where
    that arm — left, right — holds an object), at t = 0, check_period, …, duration."""
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station = diagram.GetSubsystemByName("station")
    station.initialize_grasps(context)
    simulator.Initialize()
    events, samples = [], {name: [] for name in ("time", "gripper", *ports)}

    def sample():
        samples["time"].append(context.get_time())
        samples["gripper"].append([float(any(station.is_grasped(context, g.arm, g.object_name)
                                             for g in station.layout.grasps if g.arm == arm))
                                   for arm in ("left", "right")])
        for name in ports:
            samples[name].append(np.array(diagram.GetOutputPort(name).Eval(context), copy=True))

    steps = int(np.ceil(duration / check_period - 1e-9))
    for k in tqdm(range(1, steps + 1), disable=not progress, desc="rollout", unit="slice"):
        events += update_grasps(diagram, context, grasp_tolerance)
        sample()
        simulator.AdvanceTo(min(duration, k * check_period))
    sample()
    return simulator, events, {name: np.asarray(values, float) for name, values in samples.items()}
