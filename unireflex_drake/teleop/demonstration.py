"""Run one simulated bilateral-teleoperation demonstration of any task, and label it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial
from tqdm import tqdm

from ..models.arm_plant import make_arm_control_plant
from ..station.bimanual_station import ARMS, MakeBimanualStation, arm_base_pose
from ..pose import pose_from_transform
from ..tasks import TASKS
from .force_feedback import ForceFeedbackMaster
from .labels import intent_labels, virtual_stiffness
from .master import sample_master
from .script import TeleopScript

PHASE_I, PHASE_II, RETREAT = 1, 2, 3


# The arrays of one episode, all at the fast rate with N samples; the second axis of the
# per-arm arrays is the arm, in ARMS order (left, right).
EPISODE_FIELDS = {
    "time": (),  # (N,) [s]
    "x_master": (2, 9),  # master TCP poses (pose.py layout)
    "x_slave": (2, 9),  # slave (robot) TCP poses
    "tcp_velocity": (2, 6),  # slave TCP spatial velocities [ω; v], world frame
    "wrench": (2, 6),  # compensated wrist wrenches [τ; f], world frame
    "state": (2, 14),  # proprioception [q; v]
    "gripper": (2,),  # 1 while the arm's grasp is closed
    "keypoints": None,  # (N, 3K) noisy object keypoints
    "keypoints_true": None,  # (N, 3K) the same without noise (for success tests)
    "object_contact_forces": None,  # (N, 3P) force on A from B per layout contact pair [N]
    "task_state": None,  # (N, S) the task physics' state (e.g. the note's adhesive), S ≥ 0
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
    contact arm's script segment of each sample; ``contact_axis`` (3,) and ``contact_arm`` come
    from the task's script; ``held_weight`` (3,) is the weight of what the contact arm holds
    (in its wrist reading while held) [N]; ``info`` the sampled task variables; ``success``
    the task's physical Phase I / Phase II tests (Phase II counts only after Phase I);
    ``operator_depth`` (N,) the force feedback's correction δ [m] (``force_feedback.py``; None
    when it is off)."""

    arrays: dict[str, np.ndarray]
    segment: np.ndarray
    contact_axis: np.ndarray
    contact_arm: str
    held_weight: np.ndarray
    info: dict
    success: dict[str, float] = field(default_factory=dict)
    operator_depth: np.ndarray | None = None

    @property
    def times(self) -> np.ndarray:
        return self.arrays["time"]

    @property
    def phase(self) -> np.ndarray:
        return self.arrays["phase"]

    def contact_normal_force(self) -> np.ndarray:
        """(N,) contact force along the contact axis, from the contact arm's wrist sensor [N]."""
        a = ARMS.index(self.contact_arm)
        f = self.arrays["wrench"][:, a, 3:] - self.arrays["gripper"][:, a, None] * self.held_weight
        return f @ self.contact_axis

    def intent_normal_force(self) -> np.ndarray:
        """(N,) the F_intent label's push against the contact axis, held weight removed [N]."""
        a = ARMS.index(self.contact_arm)
        F = self.arrays["F_intent"][:, a] + self.arrays["gripper"][:, a, None] * self.held_weight
        return -F @ self.contact_axis

    def summary(self) -> dict:
        measured, intent = self.contact_normal_force(), self.intent_normal_force()
        phase2 = self.phase == PHASE_II
        dt = float(np.median(np.diff(self.times)))
        contact = measured > 1.0
        return {
            **{f"success_{k}": v for k, v in self.success.items()},
            **{k: float(v) for k, v in self.info.items()},
            "duration_s": float(self.times[-1]),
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


def run_task_demonstration(scenario, progress: bool = True) -> Demonstration:
    """Builds the station, samples the task's master scripts, simulates the PD slaves, logs
    every EPISODE_FIELDS signal at the fast rate and labels it."""
    cfg, station_cfg = scenario.teleop, scenario.station
    task = TASKS[scenario.task]
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeBimanualStation(scenario, joint_pd=True))
    script: TeleopScript = task.teleop_script(station.layout, getattr(scenario, scenario.task), cfg)

    # 1. The masters: each scripted arm's TCP script, turned into a joint trajectory by IK;
    #    an unscripted arm's master holds its start.
    masters, q_master = {}, {}
    kinematics = {arm: make_arm_control_plant(arm_base_pose(station_cfg, arm)) for arm in ARMS}
    for arm in ARMS:
        plant, tcp = kinematics[arm]
        q0 = station.initial_positions[arm]
        if arm in script.masters:
            masters[arm] = sample_master(*script.masters[arm], plant, tcp, q0, cfg.sample_period)
            q_master[arm] = masters[arm].q_trajectory
        else:
            q_master[arm] = PiecewisePolynomial(q0.reshape(7, 1))
    t_end = max(float(m.times[-1]) for m in masters.values())

    # 2. The slaves: the plant's joint PD tracks the master (the contact arm's with the
    #    operator's force correction when ``teleop.force_feedback`` is on), on top of gravity
    #    compensation computed from each arm's control model.
    control_plants = []  # InverseDynamics keeps a reference: they must outlive the simulation
    feedback = None
    for arm in ARMS:
        if arm in masters:
            source = TrajectorySource(q_master[arm], 1)
        else:
            source = ConstantVectorSource(np.concatenate([station.initial_positions[arm], np.zeros(7)]))
        master = builder.AddNamedSystem(f"{arm}_master", source).get_output_port()
        if arm == script.contact_arm and cfg.force_feedback.enabled and arm in masters:
            feedback = builder.AddNamedSystem(f"{arm}_operator_force_feedback", ForceFeedbackMaster(
                cfg.force_feedback, *kinematics[arm], script.contact_axis,
                getattr(scenario, scenario.task).target_force,
                held_weight(station, arm), contact_windows(masters[arm], script.contact_segments),
                cfg.contact_threshold))
            builder.Connect(master, feedback.get_input_port(0))
            builder.Connect(station.GetOutputPort(f"{arm}.wrench"), feedback.get_input_port(1))
            master = feedback.GetOutputPort("desired_state")
        builder.Connect(master, station.GetInputPort(f"{arm}.desired_state"))
        control_plants.append(make_arm_control_plant(arm_base_pose(station_cfg, arm),
                                                     payload=station.load_setting(arm))[0])
        gravity = builder.AddNamedSystem(f"{arm}_gravity_compensation", InverseDynamics(
            control_plants[-1], InverseDynamics.InverseDynamicsMode.kGravityCompensation))
        builder.Connect(station.GetOutputPort(f"{arm}.state"), gravity.get_input_port(0))
        builder.Connect(gravity.get_output_port(0), station.GetInputPort(f"{arm}.actuation"))

    # 3. Loggers at the fast rate.
    logs = {name: LogVectorOutput(station.GetOutputPort(name), builder, cfg.log_period)
            for name in [f"{arm}.{port}" for arm in ARMS
                         for port in ("tcp_pose", "tcp_velocity", "wrench", "state")]
            + ["keypoints", "keypoints_true", "object_contact_forces"]
            + (["task_state"] if station.HasOutputPort("task_state") else [])}
    if feedback is not None:  # the master the labels are taken from is the corrected one
        logs["master_correction"] = LogVectorOutput(feedback.GetOutputPort("desired_state"), builder,
                                                    cfg.log_period)
        logs["operator_depth"] = LogVectorOutput(feedback.GetOutputPort("depth"), builder, cfg.log_period)
    diagram = builder.Build()

    # 4. Simulate, closing and opening grasps in the middle of their script segments.
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(scenario.seed))
    station.initialize_grasps(context)
    changes = sorted((0.5 * (masters[g.arm].segment_start(g.segment)
                             + masters[g.arm].segment_end(g.segment)), g)
                     for g in script.grasp_changes)
    simulator.Initialize()
    bar = tqdm(total=round(t_end, 3), unit="sim s", disable=not progress, desc="teleop demo",
               bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}<{remaining}]")
    t, pending = 0.0, list(changes)
    while t < t_end - 1e-9:
        t_next = min(t_end, t + 0.1)
        while pending and pending[0][0] <= t_next:
            t_change, g = pending.pop(0)
            simulator.AdvanceTo(t_change)
            station.set_grasp(context, g.arm, g.object_name, g.active)
        simulator.AdvanceTo(t_next)
        bar.n = min(round(t_next, 6), bar.total)  # set, not summed: 0.1 s steps overshoot it
        bar.refresh()
        t = t_next
    bar.close()
    return _assemble(scenario, station, script, masters, q_master, logs, context, changes,
                     kinematics)


def _assemble(scenario, station, script, masters, q_master, logs, context, changes,
              kinematics) -> Demonstration:
    """Turns the loggers into EPISODE_FIELDS arrays, labels both arms (an unscripted arm's
    labels are the forces it holds with) and runs the task's success tests. `kinematics`:
    arm → (control plant, TCP frame), as used for the masters' IK."""
    data = {name: log.FindLog(context) for name, log in logs.items()}
    times = data["right.state"].sample_times()
    n = len(times)
    arrays = {"time": times}
    for field_name, port in (("x_slave", "tcp_pose"), ("tcp_velocity", "tcp_velocity"),
                             ("wrench", "wrench"), ("state", "state")):
        arrays[field_name] = np.stack([data[f"{arm}.{port}"].data().T[:n] for arm in ARMS], axis=1)
    for name in ("keypoints", "keypoints_true", "object_contact_forces"):
        arrays[name] = data[name].data().T[:n]
    arrays["task_state"] = data["task_state"].data().T[:n] if "task_state" in data else np.zeros((n, 0))
    stiffness = np.asarray(scenario.station.pd_stiffness, float)
    arrays["x_master"] = np.empty((n, 2, 9))
    arrays["K_virtual"] = np.empty((n, 2, 3, 3))
    corrected = data["master_correction"].data().T[:n, :7] if "master_correction" in data else None
    for a, arm in enumerate(ARMS):
        plant, tcp = kinematics[arm]
        plant_context = plant.CreateDefaultContext()
        world = plant.world_frame()
        for i, t in enumerate(times):
            q_m = corrected[i] if corrected is not None and arm == script.contact_arm \
                else q_master[arm].value(t).ravel()
            plant.SetPositions(plant_context, q_m)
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

    # Grasp status per sample: the layout's start status, then each scheduled change.
    layout = station.layout
    arrays["gripper"] = np.zeros((n, 2))
    for g in layout.grasps:
        arrays["gripper"][:, ARMS.index(g.arm)] = float(g.active_at_start)
    for t_change, g in changes:
        arrays["gripper"][times >= t_change, ARMS.index(g.arm)] = float(g.active)

    contact_master = masters[script.contact_arm]
    segment = contact_master.segment[np.minimum(np.searchsorted(contact_master.times, times),
                                                len(contact_master.times) - 1)]
    demo = Demonstration(arrays=arrays, segment=segment, contact_axis=script.contact_axis,
                         contact_arm=script.contact_arm,
                         held_weight=held_weight(station, script.contact_arm), info=dict(layout.info),
                         operator_depth=(data["operator_depth"].data()[0, :n]
                                         if "operator_depth" in data else None))
    # Phase II: from the first contact (the ground-truth force on the task's first contact pair)
    # in a contact segment until the retreat.
    arrays["phase"] = np.full(n, PHASE_I)
    if script.engaged is not None:
        engaged = script.engaged(arrays)
    else:
        engaged = np.linalg.norm(arrays["object_contact_forces"][:, :3], axis=1) \
            > scenario.teleop.contact_threshold
    started = np.nonzero(np.isin(segment, script.contact_segments) & engaged)[0]
    if len(started):
        arrays["phase"][started[0]:] = PHASE_II
    arrays["phase"][segment == "retreat"] = RETREAT
    demo.success = TASKS[scenario.task].success(getattr(scenario, scenario.task), arrays, layout)
    return demo


def held_weight(station, arm: str) -> np.ndarray:
    """(3,) the weight [N] of the (first) object `arm` grasps in the layout, as its wrist reads
    it while held (zero if it grasps none)."""
    held = [g.object_name for g in station.layout.grasps if g.arm == arm]
    mass = sum(station.plant.GetBodyByName(name).default_mass() for name in held[:1])
    return mass * np.array([0.0, 0.0, -9.81])


def contact_windows(master, contact_segments) -> list[tuple[float, float]]:
    """(start, end) [s] of each run of consecutive `contact_segments` in `master`'s script."""
    inside = np.isin(master.segment, contact_segments)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
    times = np.concatenate([[0.0], master.times])  # sample i covers (times[i-1], times[i]]
    return [(float(times[a]), float(times[b])) for a, b in zip(edges[::2], edges[1::2])]
