"""MakeUniReflexDiagram: the station wired to ChunkPolicy, GruReflex, ContactGate and the VIC."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer, Multiplexer

from .models.arm_plant import make_arm_control_plant
from .networks import ReflexGRU
from .networks.conditioning import OBS_DIM, PROPRIO_DIM, task_index
from .scenario import Scenario
from .station.bimanual_station import ARMS, BimanualStation, MakeBimanualStation, arm_base_pose
from .systems.chunk_policy import ChunkPolicy
from .systems.contact_gate import ContactGate
from .systems.gru_reflex import GruReflex
from .systems.tcp_bias import TcpBias
from .systems.variable_impedance_controller import VariableImpedanceController

# The reflex's feedback e_t, in this order: (station port, size).
FEEDBACK_PORTS = (("left.wrench", 6), ("right.wrench", 6), ("left.tcp_pose", 9),
                  ("right.tcp_pose", 9), ("left.tcp_velocity", 6), ("right.tcp_velocity", 6))
FEEDBACK_DIM = sum(size for _, size in FEEDBACK_PORTS)
# Station outputs the diagram re-exports for logging and visualisation (the rest: use
# ``diagram.GetSubsystemByName("station")``).
EXPORTED_STATION_OUTPUTS = tuple(f"{arm}.{port}" for arm in ARMS
                                 for port in ("state", "wrench", "tcp_pose")) + (
    "observation", "keypoints_true", "object_contact_forces", "contact_results", "query_object")
# ... and these where the station has them (task physics, an enabled disturbance).
OPTIONAL_STATION_OUTPUTS = ("task_state", "disturbance_scale")


def make_reflex_network(scenario: Scenario, backbone) -> ReflexGRU:
    """An (untrained) ReflexGRU whose sizes fit `backbone` and the scenario's rates."""
    policy, reflex = scenario.controllers.policy, scenario.controllers.reflex
    ratio = policy.action_period / reflex.period
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(f"controllers.policy.action_period = {policy.action_period} s must be a "
                         f"whole multiple of controllers.reflex.period = {reflex.period} s")
    return ReflexGRU(latent_dim=backbone.latent_dim, horizon=backbone.horizon,
                     feedback_dim=FEEDBACK_DIM, hidden_dim=reflex.hidden_dim,
                     fast_steps_per_action=int(round(ratio)))


def _observation_for(builder, station: BimanualStation, backbone):
    """The station's observation as `backbone` takes it: as is, or (a backbone of several tasks,
    ``obs_dim`` = conditioning.OBS_DIM) with the keypoint part zero-padded to MAX_KEYPOINTS."""
    size = station.observation_size
    if backbone.obs_dim == size:
        return station.GetOutputPort("observation")
    n_kp, room = size - PROPRIO_DIM, OBS_DIM - PROPRIO_DIM  # keypoint entries: the task's, padded
    if not (getattr(backbone, "task_names", None) and backbone.obs_dim == OBS_DIM and n_kp <= room):
        raise ValueError(f"backbone.obs_dim = {backbone.obs_dim} but the station's observation "
                         f"has {size} entries (a multi-task backbone takes {OBS_DIM}, padded)")
    split = builder.AddNamedSystem("observation_split", Demultiplexer([n_kp, PROPRIO_DIM]))
    zeros = builder.AddNamedSystem("keypoint_padding", ConstantVectorSource(np.zeros(room - n_kp)))
    padded = builder.AddNamedSystem("padded_observation",
                                    Multiplexer([n_kp, room - n_kp, PROPRIO_DIM]))
    builder.Connect(station.GetOutputPort("observation"), split.get_input_port())
    builder.Connect(split.get_output_port(0), padded.get_input_port(0))
    builder.Connect(zeros.get_output_port(), padded.get_input_port(1))
    builder.Connect(split.get_output_port(1), padded.get_input_port(2))
    return padded.get_output_port()


def _task_of(scenario: Scenario, backbone) -> int | None:
    """The scenario's task index for a task-conditioned backbone (one with ``task_names``)."""
    names = getattr(backbone, "task_names", None)
    return None if names is None else task_index(scenario.task, names)


def MakeUniReflexDiagram(scenario: Scenario, backbone, reflex: ReflexGRU | None) -> Diagram:
    """The full UniReflex diagram (DESIGN §1) for `scenario`, with a frozen `backbone`
    (a ``ChunkBackbone``; a multi-task one gets the padded observation and the scenario's task)
    and a `reflex` network — or, with ``reflex=None``, the frozen policy alone under fixed
    impedance (the VICs hold K_base on the chunk's pose targets: gate 0, no GRU, no gates).

    Subsystems are named ``station``, ``chunk_policy``, ``gru_reflex``, ``{arm}_gate``,
    ``{arm}_vic`` (and ``tcp_bias`` with ``scenario.tcp_bias`` enabled: between the policy's
    pose target and that arm's VIC); the diagram exports ``{arm}.gripper_target`` and the
    station outputs EXPORTED_STATION_OUTPUTS (and those of OPTIONAL_STATION_OUTPUTS it has) by
    name. The chunk refresh is ``controllers.policy.execute_steps``, or the backbone's own if
    that is unset.

    Before simulating, call ``diagram.GetSubsystemByName("station").initialize_grasps(context)``
    on the root context (see ``BimanualStation``).
    """
    builder = DiagramBuilder()
    station: BimanualStation = builder.AddSystem(MakeBimanualStation(scenario))
    observation = _observation_for(builder, station, backbone)
    if reflex is not None and (reflex.feedback_dim != FEEDBACK_DIM
                               or reflex.latent_dim != backbone.latent_dim
                               or reflex.horizon != backbone.horizon):
        raise ValueError(
            f"reflex (feedback_dim={reflex.feedback_dim}, latent_dim={reflex.latent_dim}, "
            f"horizon={reflex.horizon}) does not fit backbone (latent_dim={backbone.latent_dim}, "
            f"horizon={backbone.horizon}) and feedback_dim={FEEDBACK_DIM}")
    controllers = scenario.controllers

    # 1. The slow policy sees the noisy keypoints and the TCP poses, never force.
    policy = builder.AddNamedSystem("chunk_policy", ChunkPolicy(
        backbone, controllers.policy.action_period,
        controllers.policy.resolved_execute_steps(backbone), controllers.policy.latency,
        seed=scenario.seed, task=_task_of(scenario, backbone)))
    builder.Connect(observation, policy.GetInputPort("observation"))

    # 2. The fast reflex reads the hooked latent z, the chunk count and the feedback e_t.
    if reflex is not None:
        gru = builder.AddSystem(GruReflex(reflex, controllers.reflex.period))
        builder.Connect(policy.GetOutputPort("z"), gru.GetInputPort("z"))
        builder.Connect(policy.GetOutputPort("chunk_count"), gru.GetInputPort("chunk_count"))
        feedback = builder.AddNamedSystem("reflex_feedback",
                                          Multiplexer([size for _, size in FEEDBACK_PORTS]))
        for i, (port, _) in enumerate(FEEDBACK_PORTS):
            builder.Connect(station.GetOutputPort(port), feedback.get_input_port(i))
        builder.Connect(feedback.get_output_port(), gru.GetInputPort("feedback"))
        pose = builder.AddNamedSystem("reflex_pose", Multiplexer([9, 9]))
        for i, arm in enumerate(ARMS):
            builder.Connect(station.GetOutputPort(f"{arm}.tcp_pose"), pose.get_input_port(i))
        builder.Connect(pose.get_output_port(), gru.GetInputPort("pose"))
    else:  # fixed impedance: g = 0, so the VICs never read the (zero) reflex inputs
        no_reflex = {name: builder.AddNamedSystem(f"no_reflex_{name}", ConstantVectorSource(
            np.zeros(size))) for name, size in (("gate", 1), ("x_reflex", 9), ("F_ref", 3),
                                                ("Phi_K", 3))}

    # 3. Per arm: the contact gate and the variable impedance controller.
    for arm in ARMS:
        control_plant, tcp = make_arm_control_plant(arm_base_pose(scenario.station, arm))
        vic = builder.AddNamedSystem(f"{arm}_vic", VariableImpedanceController(
            control_plant, tcp, controllers.vic, station.initial_positions[arm], name=f"{arm}_vic"))
        builder.Connect(station.GetOutputPort(f"{arm}.state"), vic.GetInputPort("state"))
        pose_target = policy.GetOutputPort(f"{arm}.pose_target")
        if scenario.tcp_bias.enabled and scenario.tcp_bias.arm == arm:
            bias = builder.AddSystem(TcpBias(scenario.tcp_bias.sample(scenario.seed),
                                             only_when_closed=scenario.tcp_bias.start == "grasp"))
            builder.Connect(pose_target, bias.GetInputPort("pose_target"))
            builder.Connect(policy.GetOutputPort(f"{arm}.gripper_target"),
                            bias.GetInputPort("gripper_target"))
            pose_target = bias.GetOutputPort("biased_pose_target")
        builder.Connect(pose_target, vic.GetInputPort("pose_target"))
        if reflex is not None:
            gate = builder.AddNamedSystem(f"{arm}_gate", ContactGate(controllers.gate,
                                                                     name=f"{arm}_gate"))
            builder.Connect(station.GetOutputPort(f"{arm}.wrench"), gate.GetInputPort("wrench"))
            builder.Connect(gate.GetOutputPort("gate"), vic.GetInputPort("gate"))
            for port in ("x_reflex", "F_ref", "Phi_K"):
                builder.Connect(gru.GetOutputPort(f"{arm}.{port}"), vic.GetInputPort(port))
        else:
            for port, source in no_reflex.items():
                builder.Connect(source.get_output_port(), vic.GetInputPort(port))
        builder.Connect(vic.GetOutputPort("torque"), station.GetInputPort(f"{arm}.actuation"))
        builder.ExportOutput(policy.GetOutputPort(f"{arm}.gripper_target"), f"{arm}.gripper_target")

    for name in EXPORTED_STATION_OUTPUTS + tuple(
            n for n in OPTIONAL_STATION_OUTPUTS if station.HasOutputPort(n)):
        builder.ExportOutput(station.GetOutputPort(name), name)
    diagram = builder.Build()
    diagram.set_name("unireflex" if reflex is not None else "frozen_policy")
    return diagram
