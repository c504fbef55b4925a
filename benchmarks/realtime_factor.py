"""Real-time factor of the full UniReflex diagram vs the same plant under Drake's C++
JointStiffnessController, in one run, on one core.

Both start from the same Wipe (Incline) state: the right hand holds the wiper pressed on the
board, the left hand holds the board. The UniReflex diagram runs ChunkPolicy with an
``MlpChunkBackbone`` (≥ 1 M parameters) at the chunk rate, GruReflex (hidden 256) at 100 Hz,
both gates and both VICs at every 1 ms plant step. The networks are untrained: their output
statistics are set to the contact operating point so that the arms stay in contact (this
measures compute, not skill).

Each repeat runs both diagrams back to back (the machine's load changes both alike); the
medians and their ratio are the result. Then one instrumented pass of the full diagram
(``analysis.timing.record_timing`` / ``analysis.budget``: exclusive, overhead-corrected
Python callback times) gives each block's cost per plant step.

    python benchmarks/realtime_factor.py [--duration 3] [--repeats 3] [--no-budget]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.controllers import JointStiffnessController  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402
from pydrake.systems.primitives import ConstantVectorSource  # noqa: E402

from unireflex_drake.diagram import MakeUniReflexDiagram, make_reflex_network  # noqa: E402
from unireflex_drake.models.arm_plant import make_arm_control_plant  # noqa: E402
from unireflex_drake.networks import MlpChunkBackbone  # noqa: E402
from unireflex_drake.networks.reflex_gru import REFLEX_OUTPUT_DIM, REFLEX_SLICES  # noqa: E402
from unireflex_drake.pose import pose_from_transform  # noqa: E402
from unireflex_drake.scenario import load_scenario  # noqa: E402
from unireflex_drake.station.bimanual_station import ARMS, MakeBimanualStation, arm_base_pose  # noqa: E402
from unireflex_drake.kinematics import solve_tcp_ik  # noqa: E402
from pydrake.math import RigidTransform  # noqa: E402

PRESS = 0.02  # target 2 cm into the board (the left arm holding it yields too) [m]
PUSH = 8.0  # F_ref magnitude into the board [N]


def operating_point(scenario):
    """TCP targets per arm (the right one pressed into the board) and the board normal."""
    station = MakeBimanualStation(scenario)
    X_WB = station.layout.object("board").X_WO
    n = X_WB.rotation().matrix()[:, 2]
    targets = {"left": station.layout.initial_tcp_poses["left"],
               "right": RigidTransform(-PRESS * n) @ station.layout.initial_tcp_poses["right"]}
    return station, targets, n


def unireflex_diagram(scenario):
    station, targets, n = operating_point(scenario)
    backbone = MlpChunkBackbone(obs_dim=station.observation_size)
    action_mean = np.concatenate([pose_from_transform(targets["left"]), [1.0],
                                  pose_from_transform(targets["right"]), [1.0]])
    backbone.set_normalizer(np.zeros(backbone.obs_dim), np.ones(backbone.obs_dim),
                            action_mean, np.full(backbone.action_dim, 1e-4))
    reflex = make_reflex_network(scenario, backbone)
    out_mean, out_std = np.zeros(REFLEX_OUTPUT_DIM), np.ones(REFLEX_OUTPUT_DIM)
    for arm in ARMS:
        out_std[REFLEX_SLICES[arm]["delta_x"]] = 1e-4
        out_std[REFLEX_SLICES[arm]["F_ref"]] = 1e-3
    out_mean[REFLEX_SLICES["right"]["F_ref"]] = -PUSH * n
    reflex.set_normalizer(np.zeros(reflex.feedback_dim), np.ones(reflex.feedback_dim),
                          out_mean, out_std)
    n_params = sum(p.numel() for p in backbone.parameters())
    return MakeUniReflexDiagram(scenario, backbone, reflex), n_params, n


def cpp_floor_diagram(scenario):
    """The same station under JointStiffnessController (C++), holding the pressed pose."""
    builder = DiagramBuilder()
    station, targets, n = operating_point(scenario)
    builder.AddSystem(station)
    keep_alive = []
    for arm in ARMS:
        plant, tcp = make_arm_control_plant(arm_base_pose(scenario.station, arm))
        keep_alive.append(plant)
        q = solve_tcp_ik(plant, plant.CreateDefaultContext(), tcp, targets[arm],
                         station.initial_positions[arm], station.initial_positions[arm])
        controller = builder.AddNamedSystem(f"{arm}_stiffness", JointStiffnessController(
            plant, kp=np.array([600.0] * 4 + [150.0] * 3), kd=np.array([40.0] * 4 + [6.0] * 3)))
        desired = builder.AddNamedSystem(f"{arm}_desired", ConstantVectorSource(np.r_[q, np.zeros(7)]))
        builder.Connect(station.GetOutputPort(f"{arm}.state"),
                        controller.get_input_port_estimated_state())
        builder.Connect(desired.get_output_port(), controller.get_input_port_desired_state())
        builder.Connect(controller.get_output_port_actuation(),
                        station.GetInputPort(f"{arm}.actuation"))
    builder.ExportOutput(station.GetOutputPort("right.wrench"), "right.wrench")
    diagram = builder.Build()
    diagram._keep_alive = keep_alive  # the controllers reference these plants
    return diagram, n


def realtime_factor(diagram, n, duration: float) -> tuple[float, float]:
    """(simulated s per wall s, mean normal force on the right hand [N])."""
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.GetSubsystemByName("station").initialize_grasps(context)
    simulator.Initialize()
    forces = []
    start = time.perf_counter()
    t = 0.0
    while t < duration - 1e-9:
        t = min(duration, t + 0.05)
        simulator.AdvanceTo(t)
        forces.append(diagram.GetOutputPort("right.wrench").Eval(context)[3:] @ n)
    wall = time.perf_counter() - start
    return duration / wall, float(np.mean(forces[len(forces) // 2:]))


def block_costs(diagram, duration: float) -> tuple[dict[str, float], float]:
    """({block: µs per plant step}, real-time factor of the instrumented pass's plain run)."""
    from unireflex_drake.analysis.budget import compute_budget
    from unireflex_drake.analysis.timing import record_timing

    budget = compute_budget(record_timing(
        diagram, duration,
        prepare=lambda d, c: d.GetSubsystemByName("station").initialize_grasps(c)))
    steps_per_s = 1.0 / budget.tick_period
    return ({block: us / steps_per_s for block, us in budget.blocks.items()},
            budget.real_time_factor)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each (the median is kept)")
    parser.add_argument("--no-budget", action="store_true", help="skip the per-block costs")
    args = parser.parse_args()
    torch.set_num_threads(1)
    scenario = load_scenario("wipe_incline_benchmark")
    full, n_params, n = unireflex_diagram(scenario)
    floor, _ = cpp_floor_diagram(scenario)
    print(f"backbone parameters: {n_params / 1e6:.2f} M; reflex hidden "
          f"{scenario.controllers.reflex.hidden_dim} at {1 / scenario.controllers.reflex.period:.0f} Hz;"
          f" plant step {scenario.station.time_step * 1e3:.1f} ms; {args.duration:.1f} sim s per run")
    runs = {"full": [], "floor": [], "force": []}
    for i in range(args.repeats):
        rtf_full, force = realtime_factor(full, n, args.duration)
        rtf_floor, floor_force = realtime_factor(floor, n, args.duration)
        runs["full"].append(rtf_full)
        runs["floor"].append(rtf_floor)
        runs["force"].append((force, floor_force))
        print(f"repeat {i + 1}: full UniReflex {rtf_full:.2f}x, C++ floor {rtf_floor:.2f}x real time,"
              f" ratio {rtf_full / rtf_floor:.2f} (mean normal force {force:.1f} / {floor_force:.1f} N)")
    full_rtf, floor_rtf = statistics.median(runs["full"]), statistics.median(runs["floor"])
    print(f"full UniReflex diagram:          {full_rtf:.2f}x real time (median of {args.repeats})")
    print(f"C++ JointStiffnessController:    {floor_rtf:.2f}x real time (median of {args.repeats})")
    print(f"ratio full / C++ floor:          {full_rtf / floor_rtf:.2f}")
    print(f"per plant step: full {1e3 / full_rtf:.0f} µs, floor {1e3 / floor_rtf:.0f} µs "
          f"(scenario time step {scenario.station.time_step * 1e3:.0f} ms)")
    if args.no_budget:
        return
    costs, rtf = block_costs(full, args.duration)
    print(f"\nper-block cost of the full diagram, µs per plant step (instrumented pass; its plain "
          f"run {rtf:.2f}x real time):")
    for block, us in costs.items():
        print(f"  {block:34s} {us:7.1f}")
    print(f"  {'total':34s} {sum(costs.values()):7.1f}")


if __name__ == "__main__":
    main()
