"""MakeUniReflexDiagram: the station wired to ChunkPolicy, GruReflex, ContactGate and the VIC."""

from __future__ import annotations

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Multiplexer

from .models.arm_plant import make_arm_control_plant
from .networks import ReflexGRU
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
    "observation", "contact_results", "query_object")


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


def MakeUniReflexDiagram(scenario: Scenario, backbone, reflex: ReflexGRU) -> Diagram:
    """The full UniReflex diagram (DESIGN §1) for `scenario`, with a frozen `backbone`
    (a ``ChunkBackbone``) and a `reflex` network. Subsystems are named ``station``,
    ``chunk_policy``, ``gru_reflex``, ``{arm}_gate``, ``{arm}_vic`` (and ``tcp_bias`` with ``scenario.tcp_bias``
    enabled: between the policy's pose target and that arm's VIC); the diagram exports
    ``{arm}.gripper_target`` and the station outputs EXPORTED_STATION_OUTPUTS by name.

    Before simulating, call ``diagram.GetSubsystemByName("station").initialize_grasps(context)``
    on the root context (see ``BimanualStation``).
    """
    builder = DiagramBuilder()
    station: BimanualStation = builder.AddSystem(MakeBimanualStation(scenario))
    if backbone.obs_dim != station.observation_size:
        raise ValueError(f"backbone.obs_dim = {backbone.obs_dim} but the {scenario.task} "
                         f"station's observation has {station.observation_size} entries")
    if reflex.feedback_dim != FEEDBACK_DIM or reflex.latent_dim != backbone.latent_dim \
            or reflex.horizon != backbone.horizon:
        raise ValueError(
            f"reflex (feedback_dim={reflex.feedback_dim}, latent_dim={reflex.latent_dim}, "
            f"horizon={reflex.horizon}) does not fit backbone (latent_dim={backbone.latent_dim}, "
            f"horizon={backbone.horizon}) and feedback_dim={FEEDBACK_DIM}")
    controllers = scenario.controllers

    # 1. The slow policy sees the noisy keypoints and the TCP poses, never force.
    policy = builder.AddNamedSystem("chunk_policy", ChunkPolicy(
        backbone, controllers.policy.action_period, controllers.policy.execute_steps,
        controllers.policy.latency, seed=scenario.seed))
    builder.Connect(station.GetOutputPort("observation"), policy.GetInputPort("observation"))

    # 2. The fast reflex reads the hooked latent z, the chunk count and the feedback e_t.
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

    # 3. Per arm: the contact gate and the variable impedance controller.
    for arm in ARMS:
        gate = builder.AddNamedSystem(f"{arm}_gate", ContactGate(controllers.gate, name=f"{arm}_gate"))
        builder.Connect(station.GetOutputPort(f"{arm}.wrench"), gate.GetInputPort("wrench"))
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
        for port in ("x_reflex", "F_ref", "Phi_K"):
            builder.Connect(gru.GetOutputPort(f"{arm}.{port}"), vic.GetInputPort(port))
        builder.Connect(gate.GetOutputPort("gate"), vic.GetInputPort("gate"))
        builder.Connect(vic.GetOutputPort("torque"), station.GetInputPort(f"{arm}.actuation"))
        builder.ExportOutput(policy.GetOutputPort(f"{arm}.gripper_target"), f"{arm}.gripper_target")

    for name in EXPORTED_STATION_OUTPUTS:
        builder.ExportOutput(station.GetOutputPort(name), name)
    diagram = builder.Build()
    diagram.set_name("unireflex")
    return diagram
