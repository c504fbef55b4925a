"""MakeUniReflexDiagram: the station wired to ChunkPolicy, GruReflex, ContactGate and the VIC."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (Adder, ConstantVectorSource, Demultiplexer, MatrixGain,
                                        Multiplexer)

from .models.arm_plant import make_arm_control_plant
from .networks import ReflexGRU
from .networks.reflex_feedback import FEEDBACK, FEEDBACK_DIM
from .networks.conditioning import OBS_DIM, PROPRIO_DIM, task_index
from .networks.force_aware import FORCE_SIGNALS, ForceInput, force_input
from .networks.reactive_diffusion import ReactiveDiffusionBackbone
from .scenario import Scenario
from .station.bimanual_station import ARMS, BimanualStation, MakeBimanualStation, arm_base_pose
from .systems.actuation_monitor import ActuationMonitor
from .systems.axis_held_target import AxisHeldTarget
from .systems.chunk_policy import ChunkPolicy
from .systems.contact_gate import ContactGate
from .systems.external_joint_torque import ExternalJointTorque
from .systems.faults import ReflexOutputFault, WrenchFault
from .systems.force_history import ForceHistory
from .systems.gru_reflex import GruReflex
from .systems.policy_overrun import OverrunChunkPolicy
from .systems.reactive_chunk_policy import ReactiveChunkPolicy
from .systems.tcp_bias import TcpBias
from .systems.variable_impedance_controller import VariableImpedanceController

GRAVITY = np.array([0.0, 0.0, -9.81])
# Station outputs the diagram re-exports for logging and visualisation (the rest: use
# ``diagram.GetSubsystemByName("station")``).
EXPORTED_STATION_OUTPUTS = tuple(f"{arm}.{port}" for arm in ARMS
                                 for port in ("state", "wrench", "tcp_pose")) + (
    "observation", "keypoints_true", "object_contact_forces", "contact_results", "query_object")
# ... and these where the station has them (task physics, an enabled disturbance).
OPTIONAL_STATION_OUTPUTS = ("task_state", "disturbance_scale")


def reflex_contract(scenario: Scenario, backbone) -> dict:
    """What a reflex trained for `scenario` and `backbone` must be deployed with (its
    ``contract``): how its Δx makes x_reflex, the rates, the inference latency, the chunk
    refresh, the feedback layout and the gate that makes its ``{arm}.gate`` feedback. (The
    backbone it reads z from is bound by its checkpoint: ``load_reflex(path, backbone)``; the
    feedback's normalisation travels inside the network.)"""
    policy, gate = scenario.controllers.policy, scenario.controllers.gate
    return {"x_reflex": X_REFLEX, "reflex_period": scenario.controllers.reflex.period,
            "action_period": policy.action_period, "latency": policy.latency,
            "execute_steps": policy.resolved_execute_steps(backbone),
            "feedback": [[name, size] for name, size in FEEDBACK],
            "gate": {name: getattr(gate, name) for name in GATE_CONTRACT}}


# What the diagram makes of the reflex's Δx (its contract's "x_reflex"; ``_add_reflex``).
X_REFLEX = "chunk pose target - [delta_x; 0]"
# The gate parameters a reflex's ``{arm}.gate`` feedback depends on (its contract's "gate").
GATE_CONTRACT = ("period", "axis_weights", "force_on", "force_off", "debounce_on", "debounce_off",
                 "ramp_time", "filter_time_constant", "arm_after", "grasp_settle")


def check_reflex_contract(reflex: ReflexGRU, scenario: Scenario, backbone,
                          allow: tuple[str, ...] = ()) -> None:
    """Raise ValueError, naming the setting and both values, if `reflex`'s contract differs from
    what `scenario` and `backbone` give (an empty contract, an untrained reflex, is not checked).
    `allow`: contract keys an experiment varies on purpose (the rate sweep's "latency")."""
    if not reflex.contract:
        return
    expected = {k: v for k, v in reflex_contract(scenario, backbone).items() if k not in allow}
    where = {"x_reflex": "the x_reflex composition", "reflex_period": "controllers.reflex.period",
             "action_period": "controllers.policy.action_period",
             "latency": "controllers.policy.latency",
             "execute_steps": "controllers.policy.execute_steps", "feedback": "the feedback layout"}
    for key, mine in expected.items():
        theirs = reflex.contract.get(key)
        if key == "gate":
            for name in GATE_CONTRACT:
                a, b = (theirs or {}).get(name), mine[name]
                if not _same(a, b):
                    raise ValueError(f"the reflex was trained with controllers.gate.{name} = {a!r}; "
                                     f"the scenario has {b!r} (its gate feedback would mean "
                                     f"something else)")
        elif not _same(theirs, mine):
            raise ValueError(f"the reflex was trained with {where[key]} = {theirs!r}; the scenario "
                             f"and backbone give {mine!r}")


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(float(a) - float(b)) <= 1e-9 * max(1.0, abs(float(b)))
    return a == b


def make_reflex_network(scenario: Scenario, backbone) -> ReflexGRU:
    """An (untrained) ReflexGRU whose sizes fit `backbone` and the scenario's rates (no contract:
    an untrained reflex runs in any diagram)."""
    policy, reflex = scenario.controllers.policy, scenario.controllers.reflex
    ratio = policy.action_period / reflex.period
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(f"controllers.policy.action_period = {policy.action_period} s must be a "
                         f"whole multiple of controllers.reflex.period = {reflex.period} s")
    return ReflexGRU(latent_dim=backbone.latent_dim, horizon=backbone.horizon,
                     feedback_dim=FEEDBACK_DIM, hidden_dim=reflex.hidden_dim,
                     fast_steps_per_action=int(round(ratio)))


def holding_networks(scenario: Scenario, poses: dict, grippers: dict, obs_dim: int,
                     reflex: bool = True, pose_std: float = 1e-5, force_std: float = 1e-5,
                     backbone=None, latent_dim: int = 256, widths=(512, 512)):
    """(backbone, reflex or None): untrained networks whose output statistics command fixed
    targets — an ``MlpChunkBackbone`` (`latent_dim`, `widths`) whose chunk is `poses[arm]` (9) /
    `grippers[arm]` whatever it sees (or `backbone`, left as it is), and a reflex whose Δx ≈ 0
    (the chunk's pose in Phase II) and F_ref ≈ 0 (output std `pose_std`, `force_std`): the
    diagram's wiring and timing without learned behaviour (timing analyses, fault tests)."""
    from .networks import REFLEX_OUTPUT_DIM, REFLEX_SLICES, MlpChunkBackbone

    if backbone is None:
        backbone = MlpChunkBackbone(obs_dim=obs_dim, latent_dim=latent_dim, widths=tuple(widths))
        backbone.set_normalizer(np.zeros(obs_dim), np.ones(obs_dim),
                                np.concatenate([poses["left"], [grippers["left"]], poses["right"],
                                                [grippers["right"]]]),
                                np.full(backbone.action_dim, pose_std))
    if not reflex:
        return backbone, None
    net = make_reflex_network(scenario, backbone)
    out_mean, out_std = np.zeros(REFLEX_OUTPUT_DIM), np.ones(REFLEX_OUTPUT_DIM)
    for fields in REFLEX_SLICES.values():
        out_std[fields["delta_x"]] = pose_std
        out_std[fields["F_ref"]] = force_std
    net.set_normalizer(np.zeros(net.feedback_dim), np.ones(net.feedback_dim), out_mean, out_std)
    return backbone, net


def _observation_for(builder, scenario: Scenario, station: BimanualStation, backbone):
    """The station's observation as `backbone` takes it: as is, or (a backbone of several tasks,
    conditioning.OBS_DIM entries before any force input) with the keypoint part zero-padded to
    MAX_KEYPOINTS; a force-aware backbone's (``networks.force_aware``) then ends with its force
    history (``_force_history``)."""
    size, force = station.observation_size, force_input(backbone)
    width = backbone.obs_dim - (force.size if force else 0)  # what comes before the force history
    if width == size:
        observation = station.GetOutputPort("observation")
    else:
        n_kp, room = size - PROPRIO_DIM, OBS_DIM - PROPRIO_DIM  # keypoint entries: the task's, padded
        if not (getattr(backbone, "task_names", None) and width == OBS_DIM and n_kp <= room):
            raise ValueError(f"backbone.obs_dim = {backbone.obs_dim} but the station's observation "
                             f"has {size} entries (a multi-task backbone takes {OBS_DIM}, padded"
                             + (f", then its {force.size}-entry force history)" if force else ")"))
        split = builder.AddNamedSystem("observation_split", Demultiplexer([n_kp, PROPRIO_DIM]))
        zeros = builder.AddNamedSystem("keypoint_padding", ConstantVectorSource(np.zeros(room - n_kp)))
        padded = builder.AddNamedSystem("padded_observation",
                                        Multiplexer([n_kp, room - n_kp, PROPRIO_DIM]))
        builder.Connect(station.GetOutputPort("observation"), split.get_input_port())
        builder.Connect(split.get_output_port(0), padded.get_input_port(0))
        builder.Connect(zeros.get_output_port(), padded.get_input_port(1))
        builder.Connect(split.get_output_port(1), padded.get_input_port(2))
        observation = padded.get_output_port()
    if force is None:
        return observation
    with_force = builder.AddNamedSystem("force_observation", Multiplexer([width, force.size]))
    builder.Connect(observation, with_force.get_input_port(0))
    builder.Connect(_force_history(builder, scenario, station, force), with_force.get_input_port(1))
    return with_force.get_output_port()


def _force_history(builder, scenario: Scenario, station: BimanualStation, force: ForceInput):
    """The output port of ``force_history``: the last `force.history` samples of both arms'
    force signal (``networks.force_aware.FORCE_SIGNALS``: the wrist wrenches, or each arm's
    ``ExternalJointTorque`` of its state and wrench), `force.period` apart — the history
    ``force_signals.episode_signal`` makes of a logged episode."""
    size = FORCE_SIGNALS[force.signal] // len(ARMS)
    signal = builder.AddNamedSystem("force_signal", Multiplexer([size] * len(ARMS)))
    for a, arm in enumerate(ARMS):
        source = station.GetOutputPort(f"{arm}.wrench")
        if force.signal == "joint_torque":
            torque = builder.AddNamedSystem(f"{arm}_external_torque", ExternalJointTorque(
                arm_base_pose(scenario.station, arm), name=f"{arm}_external_torque"))
            builder.Connect(station.GetOutputPort(f"{arm}.state"), torque.GetInputPort("state"))
            builder.Connect(source, torque.GetInputPort("wrench"))
            source = torque.GetOutputPort("torque")
        builder.Connect(source, signal.get_input_port(a))
    history = builder.AddSystem(ForceHistory(FORCE_SIGNALS[force.signal], force.history,
                                             force.period))
    builder.Connect(signal.get_output_port(), history.GetInputPort("signal"))
    return history.GetOutputPort("history")


def manual_schedule(scenario: Scenario, layout) -> dict[str, tuple[np.ndarray, np.ndarray | None]]:
    """{arm: (F (3,), push)}: Table 2's hand-set ``manual`` schedule for the task `layout` of
    `scenario` (also the DAgger expert, ``training/dagger.py``). F, the force on the environment:
    the task's target force along its contact axis on the contact arm, zero on the other; push:
    on the contact arm of an insertion (``TeleopScript.hold_axis_at_hand``) F's unit direction,
    along which its target is held at the hand (``systems/axis_held_target.py``), else None
    (the chunk's target)."""
    from .tasks import TASKS

    cfg = getattr(scenario, scenario.task)
    script = TASKS[scenario.task].teleop_script(layout, cfg, scenario.teleop)
    push = -np.asarray(script.contact_axis, float) / np.linalg.norm(script.contact_axis)
    return {arm: (cfg.target_force * push, push if script.hold_axis_at_hand else None)
            if arm == script.contact_arm else (np.zeros(3), None) for arm in ARMS}


def _add_reflex(builder, scenario: Scenario, station, policy, reflex: ReflexGRU, gates: dict,
                vics: dict, targets: dict) -> None:
    """The GRU reflex — its feedback ``FEEDBACK`` (both TCP poses, both gates) — and per arm
    its outputs into the VIC, as ``controllers.ablation`` says (``controllers_config.ABLATIONS``):
    x_reflex = the chunk's (possibly biased) pose target − [Δx; 0], F_ref and Φ_K as they come,
    the gate's g and its contact force (the VIC bounds g·F_ref by it); the compositions are C++
    systems (an Adder and MatrixGains)."""
    controllers, faults = scenario.controllers, scenario.faults
    ablation, vic_params = controllers.ablation, controllers.vic
    gru = builder.AddSystem(GruReflex(reflex, controllers.reflex.period))
    builder.Connect(policy.GetOutputPort("z"), gru.GetInputPort("z"))
    builder.Connect(policy.GetOutputPort("chunk_count"), gru.GetInputPort("chunk_count"))
    feedback = builder.AddNamedSystem("reflex_feedback", Multiplexer([size for _, size in FEEDBACK]))
    for i, (field, _) in enumerate(FEEDBACK):
        arm, name = field.split(".")
        source = gates[arm].GetOutputPort("gate") if name == "gate" else station.GetOutputPort(field)
        builder.Connect(source, feedback.get_input_port(i))
    builder.Connect(feedback.get_output_port(), gru.GetInputPort("feedback"))
    pose = builder.AddNamedSystem("reflex_pose", Multiplexer([9, 9]))
    for i, arm in enumerate(ARMS):
        builder.Connect(station.GetOutputPort(f"{arm}.tcp_pose"), pose.get_input_port(i))
    builder.Connect(pose.get_output_port(), gru.GetInputPort("pose"))

    def constant(name: str, value) -> object:
        return builder.AddNamedSystem(name, ConstantVectorSource(np.asarray(value, float))
                                      ).get_output_port()

    manual = manual_schedule(scenario, station.layout) if ablation == "manual" else {}
    phi_base = vic_params.base_phi()  # the ablations without stiffness modulation
    position = np.vstack([np.eye(3), np.zeros((6, 3))])  # a 3-vector into a pose's position
    for arm in ARMS:
        vic = vics[arm]
        delta, F_ref, Phi_K = (gru.GetOutputPort(f"{arm}.{name}") for name in ("delta_x", "F_ref", "Phi_K"))
        terms = [targets[arm]]
        if ablation == "manual" and manual[arm][1] is not None:
            held = builder.AddNamedSystem(f"{arm}_axis_held_target", AxisHeldTarget(manual[arm][1]))
            builder.Connect(targets[arm], held.GetInputPort("target"))
            builder.Connect(station.GetOutputPort(f"{arm}.tcp_pose"), held.GetInputPort("tcp_pose"))
            terms = [held.GetOutputPort("target")]
        if ablation not in ("chunk_target", "wrench_only", "manual"):
            terms.append(builder.AddNamedSystem(f"{arm}_delta_x_offset", MatrixGain(-position)))
            builder.Connect(delta, terms[-1].get_input_port())
        if ablation == "delta_x_force":  # the push as a target offset for the base stiffness
            terms.append(builder.AddNamedSystem(f"{arm}_force_as_offset", MatrixGain(
                position @ np.diag(1.0 / np.asarray(vic_params.k_base)))))
            builder.Connect(F_ref, terms[-1].get_input_port())
        if len(terms) > 1:
            adder = builder.AddNamedSystem(f"{arm}_x_reflex", Adder(len(terms), 9))
            for i, term in enumerate(terms):
                builder.Connect(term if i == 0 else term.get_output_port(), adder.get_input_port(i))
            x_reflex = adder.get_output_port()
        else:
            x_reflex = terms[0]
        if ablation in ("fixed_stiffness", "wrench_only", "delta_x_force", "manual"):
            Phi_K = constant(f"{arm}_phi_base", phi_base)
        elif ablation == "isotropic":
            Phi_K = constant(f"{arm}_phi_isotropic", np.ones(3))
        if ablation in ("no_force", "delta_x_force"):
            F_ref = constant(f"{arm}_no_force", np.zeros(3))
        elif ablation == "manual":
            F_ref = constant(f"{arm}_manual_force", manual[arm][0])
        g = constant(f"{arm}_ungated", [1.0]) if ablation == "ungated" else gates[arm].GetOutputPort("gate")
        builder.Connect(g, vic.GetInputPort("gate"))
        builder.Connect(gates[arm].GetOutputPort("contact_force"), vic.GetInputPort("contact_force"))
        reflex_out = {"x_reflex": x_reflex, "F_ref": F_ref, "Phi_K": Phi_K}
        if faults.reflex_output.mode != "none" and faults.reflex_output.arm == arm:
            fault = builder.AddNamedSystem("reflex_output_fault", ReflexOutputFault(
                faults.reflex_output, scenario.station.time_step, name="reflex_output_fault"))
            for port, source in reflex_out.items():
                builder.Connect(source, fault.GetInputPort(port))
            reflex_out = {port: fault.GetOutputPort(port) for port in reflex_out}
            builder.ExportOutput(fault.GetOutputPort("fault_log"), "faults.reflex_output")
        for port, source in reflex_out.items():
            builder.Connect(source, vic.GetInputPort(port))


def _task_of(scenario: Scenario, backbone) -> int | None:
    """The scenario's task index for a task-conditioned backbone (one with ``task_names``)."""
    names = getattr(backbone, "task_names", None)
    return None if names is None else task_index(scenario.task, names)


def MakeUniReflexDiagram(scenario: Scenario, backbone, reflex: ReflexGRU | None,
                         allow_contract: tuple[str, ...] = ()) -> Diagram:
    """The full UniReflex diagram (DESIGN §1) for `scenario`, with a frozen `backbone`
    (a ``ChunkBackbone``; a multi-task one gets the padded observation and the scenario's task,
    a force-aware baseline, ``networks.force_aware``, also its force history)
    and a `reflex` network — or, with ``reflex=None``, the frozen policy alone under fixed
    impedance (the VICs hold K_base on the chunk's pose targets: gate 0, no GRU, no gates).

    Subsystems are named ``station``, ``chunk_policy``, ``gru_reflex``, ``{arm}_gate`` (armed:
    held off at start-up and around that arm's grasp changes, and on its safe stop),
    ``{arm}_vic`` (and ``tcp_bias`` with ``scenario.tcp_bias`` enabled: between the policy's
    pose target and that arm's VIC); the diagram exports ``{arm}.gripper_target`` and the
    station outputs EXPORTED_STATION_OUTPUTS (and those of OPTIONAL_STATION_OUTPUTS it has) by
    name. The chunk refresh is ``controllers.policy.execute_steps``, or the backbone's own if
    that is unset.

    Safety and passivity: each VIC runs supervised by ``controllers.safety`` and
    ``controllers.energy_tank`` (``systems/safety_limits.py``, ``systems/energy_tank.py``): it
    reads its arm's wrench, and its ``safe_stop`` drives its gate's ``inhibit``; the diagram
    exports ``{arm}.safety_status``, ``{arm}.tank_energy`` and ``{arm}.torque``. Injected faults
    (``scenario.faults``, off by default; ``systems/faults.py``) add ``wrench_fault`` (between the
    station's wrench and the gate, the VIC and the reflex), ``reflex_output_fault`` (between the
    GRU and that arm's VIC) or an ``OverrunChunkPolicy`` as ``chunk_policy``; their logs are
    exported as ``faults.wrench``, ``faults.reflex_output`` and ``faults.policy_overrun``;
    ``faults.monitor_actuation`` adds ``{arm}_actuation_monitor`` on each arm's torque, exported
    as ``{arm}.actuation_monitor``.

    A trained reflex carries its deployment contract (``reflex_contract``: the rates, latency,
    chunk refresh, feedback layout and gate it was trained for); a scenario that differs is
    refused, naming the setting and both values (`allow_contract`: keys an experiment varies on
    purpose). ``controllers.ablation`` selects which reflex outputs reach the VICs
    (``controllers_config.ABLATIONS``).

    Before simulating, call ``diagram.GetSubsystemByName("station").initialize_grasps(context)``
    on the root context (see ``BimanualStation``).
    """
    builder = DiagramBuilder()
    station: BimanualStation = builder.AddSystem(MakeBimanualStation(scenario))
    observation = _observation_for(builder, scenario, station, backbone)
    if reflex is not None and (reflex.feedback_dim != FEEDBACK_DIM
                               or reflex.latent_dim != backbone.latent_dim
                               or reflex.horizon != backbone.horizon):
        raise ValueError(
            f"reflex (feedback_dim={reflex.feedback_dim}, latent_dim={reflex.latent_dim}, "
            f"horizon={reflex.horizon}) does not fit backbone (latent_dim={backbone.latent_dim}, "
            f"horizon={backbone.horizon}) and feedback_dim={FEEDBACK_DIM}")
    if reflex is not None:
        check_reflex_contract(reflex, scenario, backbone, allow_contract)
    controllers, faults = scenario.controllers, scenario.faults
    execute_steps = controllers.policy.resolved_execute_steps(backbone)
    if not 1 <= execute_steps <= backbone.horizon:
        raise ValueError(f"controllers.policy.execute_steps = {execute_steps} must lie in "
                         f"[1, T_slow]: the backbone's horizon T_slow = {backbone.horizon}")

    # 1. The slow policy sees the noisy keypoints and the TCP poses — never force, unless it is
    #    one of the force-aware baselines (networks/force_aware.py).
    policy_args = (backbone, controllers.policy.action_period, execute_steps,
                   controllers.policy.latency)
    policy_kwargs = dict(seed=scenario.seed, task=_task_of(scenario, backbone),
                         interpolation=controllers.policy.interpolation,
                         action_clock=controllers.policy.action_clock,
                         blend_time=controllers.policy.blend_time)
    reactive = isinstance(backbone, ReactiveDiffusionBackbone)  # decodes each waypoint with force
    if faults.policy_overrun.mode != "none":
        if reactive:
            raise ValueError(f"faults.policy_overrun = {faults.policy_overrun.mode!r} is not "
                             "implemented for the RDP-style baseline's ReactiveChunkPolicy")
        policy = OverrunChunkPolicy(*policy_args, **policy_kwargs, config=faults.policy_overrun)
    elif reactive:
        policy = ReactiveChunkPolicy(*policy_args, **policy_kwargs)
    else:
        policy = ChunkPolicy(*policy_args, **policy_kwargs)
    builder.AddNamedSystem("chunk_policy", policy)
    builder.Connect(observation, policy.GetInputPort("observation"))
    if faults.policy_overrun.mode != "none":
        builder.ExportOutput(policy.GetOutputPort("overrun_log"), "faults.policy_overrun")

    # Each arm's wrist wrench as its consumers read it: the station's, or a faulty sensor's.
    wrench = {arm: station.GetOutputPort(f"{arm}.wrench") for arm in ARMS}
    if faults.wrench.mode != "none":
        fault = builder.AddNamedSystem("wrench_fault", WrenchFault(
            faults.wrench, scenario.station.time_step, name="wrench_fault"))
        builder.Connect(wrench[faults.wrench.arm], fault.GetInputPort("wrench"))
        wrench[faults.wrench.arm] = fault.GetOutputPort("wrench")
        builder.ExportOutput(fault.GetOutputPort("fault_log"), "faults.wrench")

    # 2. Per arm: the variable impedance controller on the chunk's pose target, and (with a
    #    reflex) the contact gate, which takes out the weight of what its hand holds (the load
    #    setting) and is held off at start-up, around grasp changes and on the safe stop.
    pose_targets = builder.AddNamedSystem("pose_targets", Demultiplexer([9] * len(ARMS)))
    builder.Connect(policy.GetOutputPort("pose_targets"), pose_targets.get_input_port())
    vics, gates, targets = {}, {}, {}
    for a, arm in enumerate(ARMS):
        control_plant, tcp = make_arm_control_plant(arm_base_pose(scenario.station, arm),
                                                    payload=station.load_setting(arm))
        vic = vics[arm] = builder.AddNamedSystem(f"{arm}_vic", VariableImpedanceController(
            control_plant, tcp, controllers.vic, station.initial_positions[arm], name=f"{arm}_vic",
            safety=controllers.safety, tank=controllers.energy_tank,
            period=scenario.station.time_step))
        builder.Connect(station.GetOutputPort(f"{arm}.state"), vic.GetInputPort("state"))
        if vic.supervised:
            builder.Connect(wrench[arm], vic.GetInputPort("wrench"))
            for port in ("safety_status", "tank_energy"):
                builder.ExportOutput(vic.GetOutputPort(port), f"{arm}.{port}")
        builder.ExportOutput(vic.GetOutputPort("torque"), f"{arm}.torque")
        if faults.monitor_actuation:
            monitor = builder.AddNamedSystem(f"{arm}_actuation_monitor", ActuationMonitor(
                controllers.safety.joint_torque, controllers.safety.torque_rate,
                scenario.station.time_step, name=f"{arm}_actuation_monitor"))
            builder.Connect(vic.GetOutputPort("torque"), monitor.GetInputPort("torque"))
            builder.ExportOutput(monitor.GetOutputPort("monitor"), f"{arm}.actuation_monitor")
        pose_target = pose_targets.get_output_port(a)
        if scenario.tcp_bias.enabled and scenario.tcp_bias.arm == arm:
            bias = builder.AddSystem(TcpBias(scenario.tcp_bias.sample(scenario.seed),
                                             only_when_closed=scenario.tcp_bias.start == "grasp"))
            builder.Connect(pose_target, bias.GetInputPort("pose_target"))
            builder.Connect(policy.GetOutputPort(f"{arm}.gripper_target"),
                            bias.GetInputPort("gripper_target"))
            pose_target = bias.GetOutputPort("biased_pose_target")
        builder.Connect(pose_target, vic.GetInputPort("pose_target"))
        targets[arm] = pose_target
        builder.Connect(vic.GetOutputPort("torque"), station.GetInputPort(f"{arm}.actuation"))
        builder.ExportOutput(policy.GetOutputPort(f"{arm}.gripper_target"), f"{arm}.gripper_target")
        if reflex is None:
            continue
        gate = gates[arm] = builder.AddNamedSystem(f"{arm}_gate", ContactGate(
            controllers.gate, name=f"{arm}_gate", arming=True,
            held_weight=station.held_object_mass(arm) * GRAVITY))
        builder.Connect(wrench[arm], gate.GetInputPort("wrench"))
        builder.Connect(station.GetOutputPort(f"{arm}.grasp_status"), gate.GetInputPort("held"))
        if vic.supervised:
            builder.Connect(vic.GetOutputPort("safe_stop"), gate.GetInputPort("inhibit"))

    if reflex is None:  # fixed impedance: g = 0, so the VICs never read the (zero) reflex inputs
        for name, size in (("gate", 1), ("x_reflex", 9), ("F_ref", 3), ("Phi_K", 3)):
            source = builder.AddNamedSystem(f"no_reflex_{name}", ConstantVectorSource(np.zeros(size)))
            for vic in vics.values():
                builder.Connect(source.get_output_port(), vic.GetInputPort(name))
    else:
        _add_reflex(builder, scenario, station, policy, reflex, gates, vics, targets)

    for name in EXPORTED_STATION_OUTPUTS + tuple(
            n for n in OPTIONAL_STATION_OUTPUTS if station.HasOutputPort(n)):
        builder.ExportOutput(station.GetOutputPort(name), name)
    diagram = builder.Build()
    diagram.set_name("unireflex" if reflex is not None else "frozen_policy")
    return diagram
