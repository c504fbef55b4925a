"""Closed-loop rollout of a UniReflex diagram, with the policy's gripper commands acting on the
station's grasp constraints.

A grasp is a constraint in the plant's Context (``BimanualStation.set_grasp``), which no system
may change from inside the diagram; so the rollout advances the simulator in short slices and,
between slices, closes a grasp when its arm's ``gripper_target`` is above 0.5 *and* the hand is
at the grasp pose (within `grasp_tolerance`: the fingers' capture range), locking the object
where it is in the hand, and opens it when the command drops below 0.5.

``run_episode`` is the rollout an evaluation uses: it also injects a contact blow-up (a
state change, like the grasps), detects one, ends the episode cleanly and logs the safe stops
and faults. The t = 0 sample of a station ``wrench`` port reads +m_hand·g (the plant's sampled
reaction forces are zero before its first step); no controller reads it then.
"""

import hashlib
import json
import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.analysis import Simulator
from tqdm import tqdm

from .pose import POSITION, ROTATION_6D, rotation_error, rotation_from_6d
from .systems.contact_gate import FIRST_NONFINITE_TIME, NONFINITE_COUNT
from .systems.faults import FaultConfig, fault_record
from .systems.safety_limits import decode_status

ARMS = ("left", "right")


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
                   progress: bool = False, grasp_tolerance=(0.01, 0.1), seed: int | None = None,
                   faults=None) -> tuple[Simulator, list[str], dict[str, np.ndarray]]:
    """``run_rollout`` that also samples `ports` (``resolve_port`` names) and the grasp status at
    every check: arrays ``time`` (N,), each port (N, size) and ``gripper`` (N, 2) (1 where that
    arm — left, right — holds an object), at t = 0, check_period, …, duration. Where
    ``run_episode`` would end an episode early (a blow-up, by `faults`' limits: a
    ``FaultConfig``, None for the defaults), this raises RuntimeError."""
    simulator, log = _rollout(diagram, duration, ports, faults, check_period, progress,
                              grasp_tolerance, seed, None)
    if log.status != "ok":
        raise RuntimeError(f"rollout ended at t={log.end_time:.3f}: {log.status} ({log.message})")
    return simulator, log.events, log.arrays


def resolve_port(diagram, name: str):
    """(system, port) of a signal `name`: ``"port"`` (an output port of the diagram) or
    ``"system/port"`` (an output port of that subsystem, or where it has none of that name its
    input port: ``"right_vic/gate"`` is the g the right VIC receives). Raises KeyError naming
    what there is."""
    if "/" not in name:
        if not diagram.HasOutputPort(name):
            raise KeyError(f"the diagram has no output port {name!r}")
        return diagram, diagram.GetOutputPort(name)
    system_name, port = name.split("/", 1)
    if not diagram.HasSubsystemNamed(system_name):
        raise KeyError(f"{name!r}: the diagram has no subsystem {system_name!r}; it has "
                       f"{sorted(s.get_name() for s in diagram.GetSystems())}")
    system = diagram.GetSubsystemByName(system_name)
    if system.HasOutputPort(port):
        return system, system.GetOutputPort(port)
    if system.HasInputPort(port):
        return system, system.GetInputPort(port)
    names = [system.get_output_port(i).get_name() for i in range(system.num_output_ports())] + [
        system.get_input_port(i).get_name() for i in range(system.num_input_ports())]
    raise KeyError(f"{name!r}: {system_name} has no port {port!r}; it has {names}")


# --- episodes that end cleanly: faults, safe stops and simulator blow-ups in the log ----------
@dataclass
class EpisodeLog:
    """What one closed-loop episode did (``run_episode``).

    ``status``: "ok", "sim_blowup" (a non-finite or runaway plant state, or an error from a
    step; ``message`` says which) or "timeout" (``faults.max_wall_time``). ``arrays``: as
    ``record_rollout``'s, up to ``end_time``. ``safety``: per arm, the safe stop's record
    (``safety_limits.TripRecord.as_dict``) or None. ``faults``: a record per fault that acted."""

    status: str
    message: str
    end_time: float
    events: list[str]
    arrays: dict[str, np.ndarray]
    safety: dict[str, dict | None] = field(default_factory=dict)
    faults: list[dict] = field(default_factory=list)
    layout: object = None  # the station's task layout (what the task's success test reads)
    held_masses: dict = field(default_factory=dict)  # arm -> mass [kg] of what it grasps

    def digest(self) -> str:
        """SHA-256 of everything the log recorded (bit-exact: array bytes, dtypes, shapes, text;
        not the layout, which the scenario and seed determine)."""
        h = hashlib.sha256()
        h.update(json.dumps([self.status, self.message, self.end_time, self.events, self.safety,
                             self.faults], sort_keys=True, default=str).encode())
        for name in sorted(self.arrays):
            a = np.ascontiguousarray(self.arrays[name])
            h.update(f"{name}{a.dtype}{a.shape}".encode())
            h.update(a.tobytes())
        return h.hexdigest()


def inject_contact_blowup(station, context, config) -> dict:
    """Gives `config.object` (default: the layout's first object) the state a contact solver
    blow-up leaves: a velocity of `config.speed` m/s straight up, out of its contacts (or NaN;
    SAP's implicit step would stop a kick into the table within one step). Returns the record."""
    name = config.object or next(iter(station.object_bodies))
    if name not in station.object_bodies:
        raise ValueError(f"faults.contact_blowup.object = {name!r} is not an object of this task; "
                         f"expected one of {sorted(station.object_bodies)}")
    plant = station.plant
    speed = math.nan if config.mode == "nan" else config.speed
    plant.SetFreeBodySpatialVelocity(
        plant.GetMyMutableContextFromRoot(context), station.object_bodies[name],
        SpatialVelocity(np.zeros(3), np.array([0.0, 0.0, speed])))
    return {"fault": "contact_blowup", "time": context.get_time(), "object": name,
            "mode": config.mode}


def _runaway(station, context, limit: float, joint_limit: float) -> str | None:
    """Why the plant state is a blow-up (non-finite, a velocity above `limit`, or an arm joint
    faster than `joint_limit`), else None."""
    plant = station.plant
    pc = plant.GetMyContextFromRoot(context)
    q, v = plant.GetPositions(pc), plant.GetVelocities(pc)
    if not (np.isfinite(q).all() and np.isfinite(v).all()):
        return f"non-finite plant state at t={context.get_time():.3f}"
    i = int(np.argmax(np.abs(v)))
    if abs(v[i]) > limit:
        return (f"plant velocity {i} is {v[i]:.4g} at t={context.get_time():.3f}, above "
                f"faults.blowup_velocity = {limit:g}")
    for arm in ARMS:
        qdot = plant.GetVelocities(pc, station.arm_instances[arm])
        j = int(np.argmax(np.abs(qdot)))
        if abs(qdot[j]) > joint_limit:
            return (f"{arm} arm joint {j + 1} moves at {qdot[j]:.4g} rad/s at "
                    f"t={context.get_time():.3f}, above faults.blowup_joint_velocity = "
                    f"{joint_limit:g}")
    return None


def run_episode(diagram, duration: float, ports=(), faults=None, check_period: float = 0.01,
                progress: bool = False, grasp_tolerance=(0.01, 0.1),
                seed: int | None = None, publish=None) -> EpisodeLog:
    """A closed-loop episode that never raises for what happens inside the simulation: it
    samples `ports` (``resolve_port`` names) like ``record_rollout``, injects
    `faults.contact_blowup` (a ``FaultConfig``; None: defaults, nothing injected), checks for a
    blow-up after every slice (and catches an error from a step), stops at the first one, and
    returns the EpisodeLog with the safe stops and the faults that acted. `publish(context)`,
    if given, runs after every slice (e.g. a Meshcat view).

    `seed` (the scenario's) seeds the diagram's random sources (``SetRandomContext``, as the
    demonstrations do): without it Drake gives each RandomSource instance its own default seed,
    so the keypoint noise of a rollout depends on how many were built before it in the process."""
    return _rollout(diagram, duration, ports, faults, check_period, progress, grasp_tolerance,
                    seed, publish)[1]


def _rollout(diagram, duration, ports, faults, check_period, progress, grasp_tolerance, seed,
             publish) -> tuple[Simulator, EpisodeLog]:
    """The one rollout loop (``run_episode``'s semantics) and its simulator."""
    faults = faults if faults is not None else FaultConfig()
    station = diagram.GetSubsystemByName("station")
    blowup = faults.contact_blowup
    if blowup.enabled and blowup.object and blowup.object not in station.object_bodies:
        raise ValueError(f"faults.contact_blowup.object = {blowup.object!r} is not an object of "
                         f"this task; expected one of {sorted(station.object_bodies)}")
    resolved = {name: resolve_port(diagram, name) for name in ports}  # fail before simulating
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    if seed is not None:
        diagram.SetRandomContext(context, RandomGenerator(int(seed)))
    station.initialize_grasps(context)
    simulator.Initialize()
    events, samples, records = [], {name: [] for name in ("time", "gripper", *ports)}, []
    status, message = "ok", ""
    started = time.perf_counter()

    def sample():
        row = {"time": context.get_time(), "gripper": [
            float(any(station.is_grasped(context, g.arm, g.object_name)
                      for g in station.layout.grasps if g.arm == arm)) for arm in ARMS]}
        for name, (system, port) in resolved.items():
            row[name] = np.array(port.Eval(system.GetMyContextFromRoot(context)), copy=True)
        for name, value in row.items():
            samples[name].append(value)

    steps = int(np.ceil(duration / check_period - 1e-9))
    for k in tqdm(range(1, steps + 1), disable=not progress, desc="episode", unit="slice"):
        try:
            events += update_grasps(diagram, context, grasp_tolerance)
            if blowup.enabled and not records and context.get_time() >= blowup.time - 1e-9:
                records.append(inject_contact_blowup(station, context, blowup))
                events.append(f"t={context.get_time():.3f} contact blow-up injected on "
                              f"{records[-1]['object']}")
            sample()
            simulator.AdvanceTo(min(duration, k * check_period))
            if publish is not None:
                publish(context)
        except RuntimeError as error:  # a step (or a block seeing its state) failed
            status, message = "sim_blowup", f"{type(error).__name__}: {str(error).splitlines()[0]}"
            break
        reason = _runaway(station, context, faults.blowup_velocity, faults.blowup_joint_velocity)
        if reason is not None:
            status, message = "sim_blowup", reason
            break
        if faults.max_wall_time and time.perf_counter() - started > faults.max_wall_time:
            status, message = "timeout", (f"wall time above faults.max_wall_time = "
                                          f"{faults.max_wall_time:g} s at t={context.get_time():.3f}")
            break
    if status == "ok":
        sample()
    if status != "ok":
        events.append(f"t={context.get_time():.3f} episode ended: {status} ({message})")
    n = min(len(v) for v in samples.values())  # a failed sample leaves rows unequal
    arrays = {name: np.asarray(values[:n], float) for name, values in samples.items()}
    return simulator, EpisodeLog(status, message, float(context.get_time()), events, arrays,
                                 _safety_records(diagram, context, events),
                                 records + _fault_records(diagram, context), station.layout,
                                 {arm: station.held_object_mass(arm) for arm in ARMS})


def _safety_records(diagram, context, events: list[str]) -> dict:
    out = {}
    for arm in ARMS:
        port = f"{arm}.safety_status"
        trip = decode_status(diagram.GetOutputPort(port).Eval(context)) if diagram.HasOutputPort(
            port) else None
        out[arm] = None if trip is None else trip.as_dict()
        if trip is not None:
            events.append(f"t={trip.time:.3f} {arm} safe stop: {trip.limit} {trip.value:.4g} > "
                          f"{trip.threshold:.4g} (index {trip.index})")
    return out


def _fault_records(diagram, context) -> list[dict]:
    records = []
    for name in ("faults.wrench", "faults.reflex_output"):
        if diagram.HasOutputPort(name):
            record = fault_record(name.split(".")[1], diagram.GetOutputPort(name).Eval(context))
            if record is not None:
                records.append(record)
    if diagram.HasOutputPort("faults.policy_overrun"):
        skipped, activated = diagram.GetOutputPort("faults.policy_overrun").Eval(context).tolist()
        if skipped >= 0:
            records.append({"fault": "policy_overrun", "skipped_at": skipped,
                            "activated_at": activated if activated >= 0 else None})
    for arm in ARMS:
        name = f"{arm}_gate"
        if diagram.HasSubsystemNamed(name):
            gate = diagram.GetSubsystemByName(name)
            x = gate.GetMyContextFromRoot(context).get_discrete_state(0).value()  # the gate's main group
            if x[NONFINITE_COUNT] > 0:
                records.append({"fault": "gate_nonfinite_wrench", "arm": arm,
                                "samples": int(x[NONFINITE_COUNT]),
                                "first": float(x[FIRST_NONFINITE_TIME])})
    return records
