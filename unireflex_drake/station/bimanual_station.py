"""The simulated bimanual cell: two Panda arms with hands, a table and one task's objects."""


from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration, GeometrySet
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (Adder, ConstantVectorSource, Demultiplexer, Gain,
                                       Multiplexer, RandomSource)
from pydrake.common import RandomDistribution

from ..kernels.serial_chain import serial_chain
from ..kinematics import solve_tcp_ik_from_starts
from ..models.arm_plant import add_arm_with_hand, make_arm_control_plant
from ..models.hand import HAND_COM, HAND_MASS, TCP_OFFSET
from ..models.panda import READY_POSITIONS
from ..models.sdf import ContactMaterial, box_collision_sdf, box_visual_sdf, model_sdf
from ..tasks import TaskLayout, make_task_layout
from ..tasks.disturbance import DisturbanceConfig, ExternalPush
from .arm_sensors import ArmSensors
from .wrist_sensors import WRENCHES, WristSensors
from .object_contact_forces import ObjectContactForces
from .grasp_constraint import GraspConstraint
from .grasp_status import GraspStatus
from .object_keypoints import ObjectKeypoints

ARMS = ("left", "right")
_X_HAND_TCP = RigidTransform([0.0, 0.0, TCP_OFFSET])  # X_HandTcp: the TCP in the hand body


@dataclass
class StationConfig:
    """Plant, cell and sensor parameters (the task's objects come from its TaskLayout)."""

    # Discrete MultibodyPlant step [s] and contact modelling: the SAP solver (the grasps are
    # SAP constraints) with Castro's "lagged" convex approximation. Plain "sap" has the gliding
    # artifact of every convex approximation of Coulomb friction: a sliding body separates at a
    # normal velocity ∝ μ·slip, so the free chip box pushed sideways hopped and tumbled
    # (z +2.5 cm, ω 13 rad/s) instead of sliding, and its measured friction varied from machine
    # to machine (μ 0.35–0.49 against the plant's 0.41); lagged slides it at a = (F − μmg)/m to
    # 0.5 % (tests/test_disturbance.py), at the same cost per step.
    time_step: float = 0.001
    contact_model: str = "hydroelastic_with_fallback"
    discrete_contact_approximation: str = "lagged"
    # Arm bases at (0, ±arm_base_y, 0), facing +x: left at +y, right at −y [m].
    arm_base_y: float = 0.35
    # Std of the Gaussian noise on every keypoint coordinate [m] and its resampling period [s].
    keypoint_noise_std: float = 0.003
    keypoint_noise_period: float = 0.01
    # Gains of the plant-internal joint PD of a station built with joint_pd=True (the
    # teleoperation slave) [N m/rad], [N m s/rad].
    pd_stiffness: list[float] = field(default_factory=lambda: [1500.0] * 4 + [400.0] * 3)
    pd_damping: list[float] = field(default_factory=lambda: [60.0] * 4 + [12.0] * 3)

    def __post_init__(self):
        if not self.time_step > 0:
            raise ValueError(f"station.time_step must be > 0 s, got {self.time_step}")
        if self.discrete_contact_approximation not in ("sap", "similar", "lagged"):
            raise ValueError("station.discrete_contact_approximation must be sap, similar or "
                             f"lagged (the SAP solver, which the grasp constraints need), got "
                             f"{self.discrete_contact_approximation!r}")
        if self.keypoint_noise_std < 0 or not self.keypoint_noise_period > 0:
            raise ValueError(f"station.keypoint_noise_std must be >= 0 and keypoint_noise_period "
                             f"> 0, got {self.keypoint_noise_std}, {self.keypoint_noise_period}")
        for name in ("pd_stiffness", "pd_damping"):
            v = getattr(self, name)
            if len(v) != 7 or min(v) < 0:
                raise ValueError(f"station.{name} must be 7 non-negative gains, got {v}")


def arm_base_pose(cfg: StationConfig, arm: str) -> RigidTransform:
    """World pose of an arm's base (link 0)."""
    return RigidTransform([0.0, cfg.arm_base_y if arm == "left" else -cfg.arm_base_y, 0.0])


def _table_sdf() -> str:
    size, center = (1.4, 1.6, 0.05), (0.3, 0.0, -0.025)  # top face at z = 0
    body = (box_visual_sdf("top", size, center, (0.55, 0.45, 0.35, 1))
            + box_collision_sdf("top", size, center, ContactMaterial(compliant=False)))
    return model_sdf("table", "table", body)


class BimanualStation(Diagram):
    """Two arms, hands, table and task objects, with sensors; every port exported by name.

    .. pydrake_system::

        name: BimanualStation
        input_ports:
        - left.actuation
        - left.desired_state (joint_pd only)
        - right.actuation
        - right.desired_state (joint_pd only)
        output_ports:
        - left.state
        - left.wrench
        - left.wrench_raw
        - left.tcp_pose
        - left.tcp_velocity
        - right.state
        - right.wrench
        - right.wrench_raw
        - right.tcp_pose
        - right.tcp_velocity
        - keypoints
        - keypoints_true
        - observation
        - grasp_status
        - left.grasp_status
        - right.grasp_status
        - body_poses
        - object_contact_forces
        - task_state (tasks with task physics only)
        - disturbance_scale (with an enabled disturbance only)
        - contact_results
        - query_object

    ``{arm}.actuation`` (7) are joint torques. With ``joint_pd=True`` the plant's implicit joint
    PD (``StationConfig.pd_*``) tracks ``{arm}.desired_state`` (14, ``[q_d; v_d]``) and
    ``{arm}.actuation`` is added as feed-forward; the station then *requires* both to be
    connected (Drake ignores the actuation of a PD-controlled arm whose desired state is
    missing). Without it (the default) there is no ``desired_state`` port.
    ``{arm}.state`` is (14,) ``[q; v]``. Wrenches and TCP signals: see ``ArmSensors``.
    ``observation`` = ``[keypoints (3K), left.tcp_pose (9), right.tcp_pose (9), grasp_status
    (2)]`` — what a vision-only slow policy sees (no force); ``grasp_status`` (2) is 1 per arm
    (left, right) while its grasp is closed, as a gripper senses it (``{arm}.grasp_status``:
    that arm's entry). ``object_contact_forces``
    (3·P) is the contact force on A from B for each of the layout's ``contact_pairs`` (ground
    truth for success tests).
    ``disturbance_scale`` (1): the profile of the task's external push now (see
    ``tasks/disturbance.py``; `disturbance` = (its config, the drawn delay)).

    Grasps are SAP constraints that lock the object where it is in the hand when they close
    (``grasp_constraint.py``). A new Context has every constraint active: call
    ``initialize_grasps(context)`` before simulating, then ``set_grasp`` to switch one at run
    time.
    """

    def __init__(self, config: StationConfig, layout: TaskLayout, joint_pd: bool = False,
                 disturbance: tuple[DisturbanceConfig, float] | None = None):
        super().__init__()
        self.config, self.layout, self.joint_pd = config, layout, joint_pd
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(
            time_step=config.time_step, contact_model=config.contact_model,
            discrete_contact_approximation=config.discrete_contact_approximation), builder)
        self.plant = plant
        parser = Parser(plant)
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(
            "table", parser.AddModelsFromString(_table_sdf(), "sdf")[0]))
        self.arm_instances, self.hand_bodies, wrists = {}, {}, {}
        for arm in ARMS:
            arm_instance, hand_instance, wrists[arm] = add_arm_with_hand(
                plant, arm, arm_base_pose(config, arm))
            self.arm_instances[arm] = arm_instance
            self.hand_bodies[arm] = plant.GetBodyByName("hand", hand_instance)
        objects = {o.name: plant.GetBodyByName(o.name, parser.AddModelsFromString(o.sdf, "sdf")[0])
                   for o in layout.objects}
        self.object_bodies = objects
        self._grasps = {(g.arm, g.object_name): (GraspConstraint(
            plant, self.hand_bodies[g.arm], objects[g.object_name], _X_HAND_TCP), g.active_at_start)
            for g in layout.grasps}
        if joint_pd:
            self._set_pd_gains(config)
        plant.Finalize()
        self._set_initial_state(layout)
        self._filter_grasp_collisions(scene_graph, layout)

        sensors = {}
        wrist = builder.AddNamedSystem("wrist_sensors", WristSensors(
            self._arm_chains, {arm: wrists[arm].index() for arm in ARMS}, HAND_MASS, HAND_COM))
        builder.Connect(plant.get_reaction_forces_output_port(),
                        wrist.GetInputPort("reaction_forces"))
        wrenches = builder.AddNamedSystem("wrist_wrenches", Demultiplexer(
            [6] * len(WRENCHES) * len(ARMS)))
        builder.Connect(wrist.GetOutputPort("wrenches"), wrenches.get_input_port())
        for a, arm in enumerate(ARMS):
            instance = self.arm_instances[arm]
            state = plant.get_state_output_port(instance)
            s = builder.AddNamedSystem(f"{arm}_sensors", ArmSensors(self._arm_chains[arm],
                                                                    name=f"{arm}_sensors"))
            builder.Connect(state, s.GetInputPort("state"))
            builder.Connect(state, wrist.GetInputPort(f"{arm}.state"))
            sensors[arm] = s
            builder.ExportInput(plant.get_actuation_input_port(instance), f"{arm}.actuation")
            if joint_pd:
                builder.ExportInput(plant.get_desired_state_input_port(instance),
                                    f"{arm}.desired_state")
            builder.ExportOutput(state, f"{arm}.state")
            for w, port in enumerate(WRENCHES):
                builder.ExportOutput(wrenches.get_output_port(len(WRENCHES) * a + w),
                                     f"{arm}.{port}")
            for port in ("tcp_pose", "tcp_velocity"):
                builder.ExportOutput(s.GetOutputPort(port), f"{arm}.{port}")

        keypoints = builder.AddNamedSystem("object_keypoints", ObjectKeypoints(
            [objects[k.object_name].index() for k in layout.keypoints],
            [k.p_O for k in layout.keypoints]))
        builder.Connect(plant.get_body_poses_output_port(), keypoints.get_input_port())
        n_kp = 3 * len(layout.keypoints)
        noise = builder.AddNamedSystem("keypoint_noise", RandomSource(
            RandomDistribution.kGaussian, n_kp, config.keypoint_noise_period))
        noise_gain = builder.AddNamedSystem("keypoint_noise_std", Gain(config.keypoint_noise_std, n_kp))
        noisy = builder.AddNamedSystem("noisy_keypoints", Adder(2, n_kp))
        builder.Connect(noise.get_output_port(), noise_gain.get_input_port())
        builder.Connect(noise_gain.get_output_port(), noisy.get_input_port(1))
        builder.Connect(keypoints.get_output_port(), noisy.get_input_port(0))
        self._grasp_status = builder.AddSystem(GraspStatus(
            [float(self._grasp_at_start(arm) is not None) for arm in ARMS]))
        observation = builder.AddNamedSystem("observation", Multiplexer([n_kp, 9, 9, 2]))
        builder.Connect(noisy.get_output_port(), observation.get_input_port(0))
        builder.Connect(sensors["left"].GetOutputPort("tcp_pose"), observation.get_input_port(1))
        builder.Connect(sensors["right"].GetOutputPort("tcp_pose"), observation.get_input_port(2))
        builder.Connect(self._grasp_status.get_output_port(), observation.get_input_port(3))
        builder.ExportOutput(self._grasp_status.get_output_port(), "grasp_status")
        per_arm = builder.AddNamedSystem("grasp_status_per_arm", Demultiplexer([1] * len(ARMS)))
        builder.Connect(self._grasp_status.get_output_port(), per_arm.get_input_port())
        for a, arm in enumerate(ARMS):
            builder.ExportOutput(per_arm.get_output_port(a), f"{arm}.grasp_status")
        builder.ExportOutput(noisy.get_output_port(), "keypoints")
        builder.ExportOutput(keypoints.get_output_port(), "keypoints_true")
        builder.ExportOutput(observation.get_output_port(), "observation")
        builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
        contact_forces = builder.AddNamedSystem("object_contact_forces", ObjectContactForces(
            plant, [(objects[a], objects[b]) for a, b in layout.contact_pairs]))
        builder.Connect(plant.get_contact_results_output_port(), contact_forces.get_input_port())
        builder.ExportOutput(contact_forces.get_output_port(), "object_contact_forces")
        applied = None  # the output port of spatial forces applied to the plant, if any
        if layout.force_element is not None:  # task physics, e.g. the note's adhesive
            element = builder.AddNamedSystem("task_physics", layout.force_element(plant, objects))
            for port, instance in zip(("A_state", "B_state"), element.model_instances):
                builder.Connect(plant.get_state_output_port(instance), element.GetInputPort(port))
            builder.Connect(element.GetOutputPort("generalized_forces"),
                            plant.get_applied_generalized_force_input_port())
            builder.ExportOutput(element.GetOutputPort("state"), "task_state")
        if disturbance is not None and disturbance[0].enabled:
            applied = self._add_disturbance(builder, layout, *disturbance, contact_forces, applied)
        if applied is not None:
            builder.Connect(applied, plant.get_applied_spatial_force_input_port())
        builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
        builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
        builder.BuildInto(self)
        self.set_name("station")
        self.observation_size = observation.get_output_port().size()

    def _add_disturbance(self, builder, layout, cfg: DisturbanceConfig, delay: float,
                         contact_forces, applied):
        """The ExternalPush on `cfg.body`, triggered by the first contact pair's force, after
        the forces of `applied` (an output port or None); exports ``disturbance_scale``."""
        if cfg.body not in self.object_bodies:
            raise ValueError(f"disturbance.body {cfg.body!r} is not an object of task "
                             f"{layout.task!r}; it has {sorted(self.object_bodies)}")
        if cfg.trigger == "contact" and not layout.contact_pairs:
            raise ValueError(f"task {layout.task!r} has no contact pair to trigger a disturbance "
                             f"on; use disturbance.trigger: time")
        push = builder.AddNamedSystem("disturbance", ExternalPush(
            self.object_bodies[cfg.body].index(), cfg, delay))
        if layout.contact_pairs:
            first_pair = builder.AddNamedSystem("first_contact_pair", Demultiplexer(
                [3, 3 * len(layout.contact_pairs) - 3] if len(layout.contact_pairs) > 1 else [3]))
            builder.Connect(contact_forces.get_output_port(), first_pair.get_input_port())
            builder.Connect(first_pair.get_output_port(0), push.GetInputPort("trigger_signal"))
        else:
            zero = builder.AddNamedSystem("no_trigger_signal", ConstantVectorSource(np.zeros(3)))
            builder.Connect(zero.get_output_port(), push.GetInputPort("trigger_signal"))
        if applied is not None:
            builder.Connect(applied, push.GetInputPort("spatial_forces_in"))
        builder.ExportOutput(push.GetOutputPort("scale"), "disturbance_scale")
        return push.GetOutputPort("spatial_forces")

    def _set_pd_gains(self, config: StationConfig):
        for arm in ARMS:
            for j in range(7):  # the SDF parser made one actuator per joint, named as the joint
                self.plant.GetJointActuatorByName(
                    f"panda_joint{j + 1}", self.arm_instances[arm]).set_controller_gains(
                    PdControllerGains(p=config.pd_stiffness[j], d=config.pd_damping[j]))

    def _set_initial_state(self, layout: TaskLayout):
        """Default positions: objects at their layout poses, arms by IK at their start TCP."""
        for o in layout.objects:
            self.plant.SetDefaultFloatingBaseBodyPose(self.object_bodies[o.name], o.X_WO)
        self.initial_positions, self._arm_chains = {}, {}
        for arm in ARMS:
            arm_plant, tcp = make_arm_control_plant(arm_base_pose(self.config, arm))
            self._arm_chains[arm] = serial_chain(arm_plant, tcp).packed()
            try:
                q = solve_tcp_ik_from_starts(arm_plant, arm_plant.CreateDefaultContext(), tcp,
                                             layout.initial_tcp_poses[arm], READY_POSITIONS,
                                             READY_POSITIONS)
            except RuntimeError as error:
                raise UnreachableLayoutError(f"the {arm} arm cannot reach its start pose: "
                                             f"{error}") from None
            self.plant.SetDefaultPositions(self.arm_instances[arm], q)
            self.initial_positions[arm] = q

    def _filter_grasp_collisions(self, scene_graph, layout: TaskLayout):
        """A hand never collides with an object it is meant to grasp (the fingers hold it), nor
        do the layout's `no_collision` pairs."""
        manager = scene_graph.collision_filter_manager()
        bodies = dict(self.object_bodies, **{f"{arm}_hand": b for arm, b in self.hand_bodies.items()})
        pairs = [(f"{g.arm}_hand", g.object_name) for g in layout.grasps] + list(layout.no_collision)
        for a, b in pairs:
            manager.Apply(CollisionFilterDeclaration().ExcludeBetween(
                GeometrySet(self.plant.GetCollisionGeometriesForBody(bodies[a])),
                GeometrySet(self.plant.GetCollisionGeometriesForBody(bodies[b]))))

    def _plant_context(self, context):
        return self.plant.GetMyMutableContextFromRoot(context)

    def initialize_grasps(self, root_context):
        """Sets every grasp to its layout's start status (`root_context`: of the whole diagram);
        a grasp held from the start locks the object at its start pose in the hand."""
        for (arm, name), (_, active) in self._grasps.items():
            self.set_grasp(root_context, arm, name, active)

    def set_grasp(self, context, arm: str, object_name: str, active: bool):
        """Closes (True) or opens (False) `arm`'s grasp of `object_name` in this context. Closing
        locks the object where it is in the hand (``GraspConstraint``): nothing moves."""
        if (arm, object_name) not in self._grasps:
            raise KeyError(f"no grasp of {object_name!r} by the {arm} arm; the layout has "
                           f"{sorted(self._grasps)}")
        plant_context = self._plant_context(context)
        grasp = self._grasps[(arm, object_name)][0]
        if active:
            grasp.lock(self.plant, plant_context)
        else:
            grasp.release(self.plant, plant_context)
        held = any(g.is_locked(self.plant, plant_context)
                   for (a, _), (g, _) in self._grasps.items() if a == arm)
        self._grasp_status.set_held(self._grasp_status.GetMyMutableContextFromRoot(context),
                                   ARMS.index(arm), held)

    def is_grasped(self, context, arm: str, object_name: str) -> bool:
        return self._grasps[(arm, object_name)][0].is_locked(self.plant, self._plant_context(context))

    def held_object_mass(self, arm: str) -> float:
        """The mass [kg] of the object `arm` grasps in this layout (0 if it grasps none): what
        its gate takes out of the wrist force while the grasp is closed."""
        names = [g.object_name for g in self.layout.grasps if g.arm == arm]
        if len(names) > 1:
            raise ValueError(f"the {arm} arm has several grasps {names}; one held mass per arm")
        return self.plant.GetBodyByName(names[0]).default_mass() if names else 0.0

    def load_setting(self, arm: str) -> tuple[float, np.ndarray] | None:
        """(mass [kg], centre of mass in the TCP frame [m]) of what `arm` holds from the start,
        or None: the arm's load setting (a Franka's ``setLoad``), which every controller of the
        arm — the teleoperation slave and the VIC alike — adds to its gravity compensation. An
        object grasped later is not in it."""
        g = self._grasp_at_start(arm)
        if g is None:
            return None
        body = self.plant.GetBodyByName(g.object_name)
        return body.default_mass(), g.X_TcpObject @ body.default_com()

    def _grasp_at_start(self, arm: str):
        """The layout's grasp that `arm` holds from the start (a GraspSpec), or None."""
        return next((g for g in self.layout.grasps if g.arm == arm and g.active_at_start), None)


class UnreachableLayoutError(ValueError):
    """A drawn task layout puts an arm's start pose out of its reach (no IK solution)."""


def MakeBimanualStation(scenario, joint_pd: bool = False) -> BimanualStation:
    """Builds the station of `scenario` (a ``Scenario``), its task layout drawn from the
    scenario's seed, with the task's disturbance if enabled (its delay drawn from the seed too);
    `joint_pd`: arms driven by the plant's joint PD (see BimanualStation). A layout whose start
    poses an arm cannot reach raises UnreachableLayoutError naming the task, seed and arm."""
    task_config = getattr(scenario, scenario.task)
    layout = make_task_layout(scenario.task, task_config, scenario.seed)
    disturbance = getattr(task_config, "disturbance", None)
    delay = np.random.default_rng([scenario.seed, 2]).uniform(*disturbance.delay) \
        if disturbance is not None else 0.0
    try:
        return BimanualStation(scenario.station, layout, joint_pd,
                               (disturbance, delay) if disturbance is not None else None)
    except UnreachableLayoutError as error:
        raise UnreachableLayoutError(
            f"{scenario.task}, seed {scenario.seed}: the layout drawn from this seed is out of "
            f"reach ({error}); narrow the {scenario.task} ranges or skip this seed") from None
