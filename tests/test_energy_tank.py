"""The energy tank: its step rules, and passivity of a free arm under a fast stiffness sweep —
with the tank the stored energy stays below its start plus the tank's initial energy, without
it the same sweep pumps it far above that bound."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from unireflex_drake.models.arm_plant import add_arm_with_hand, make_arm_control_plant
from unireflex_drake.models.panda import READY_POSITIONS
from unireflex_drake.pose import pose_error, pose_from_transform
from unireflex_drake.systems.energy_tank import EnergyTankConfig, guarded_stiffness, tank_update
from unireflex_drake.systems.variable_impedance_controller import VariableImpedanceController, VicParams

X_BASE = RigidTransform([0.0, -0.35, 0.0])
DT = 0.001


def guarded(energy, k_prev, k_request, error, min_energy):
    k, cost = guarded_stiffness(energy, np.array(k_prev), np.array(k_request), np.array(error),
                                min_energy)
    return k.tolist(), cost


def test_drops_are_free_and_refill_the_tank():
    k, cost = guarded(0.0, [1000.0] * 3, [200.0] * 3, [0.1, 0.0, 0.0], 0.01)
    assert k == [200.0] * 3 and cost == pytest.approx(-0.5 * 800.0 * 0.01)


def test_rises_are_paid_and_scaled_to_what_the_tank_holds():
    k, cost = guarded(1.0, [100.0] * 3, [1100.0] * 3, [0.01, 0.0, 0.0], 0.0)
    assert k == [1100.0] * 3 and cost == pytest.approx(0.5 * 1000.0 * 1e-4)  # affordable
    k, cost = guarded(0.02, [100.0] * 3, [1100.0] * 3, [0.01, 0.01, 0.0], 0.01)
    assert cost == pytest.approx(0.01)  # exactly down to min_energy
    assert k == pytest.approx([100.0 + 1000.0 * 0.01 / 0.1] * 3)  # one factor for every rise
    k, _ = guarded(0.005, [100.0] * 3, [1100.0] * 3, [0.01, 0.0, 0.0], 0.01)
    assert k[0] == 100.0  # below min_energy: no rise at all


def test_tank_update_caps_at_max_energy():
    assert tank_update(0.5, 0.1, 0.05, 1.0) == pytest.approx(0.45)
    assert tank_update(0.9, 0.0, 0.5, 1.0) == 1.0


def test_config_is_checked():
    with pytest.raises(ValueError, match=r"energy_tank .*\(0\.5, 0\.2, 1\.0\).*min_energy <= "):
        EnergyTankConfig(min_energy=0.5, initial_energy=0.2)


class SquareWave(LeafSystem):
    """Φ_K switching between 0 and 1 every `half_period` (the fast stiffness sweep)."""

    def __init__(self, half_period):
        super().__init__()
        self._h = half_period
        self.DeclareVectorOutputPort("phi", 3, self._calc)

    def _calc(self, context, output):
        on = int(context.get_time() / self._h + 1e-9) % 2 == 1
        output.SetFromVector(np.full(3, 1.0 if on else 0.0))


def stored_energy_under_sweep(tank: EnergyTankConfig, offset=0.04, duration=1.0):
    """(E(t) (N,), H(0) + tank(0)) for a free arm whose reflex target sits `offset` m from the
    TCP, gate 1, Φ_K swept 0 ↔ 1 at 5 Hz. E = kinetic + ½ x̃ᵀ K x̃ (the applied K)."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=DT), builder)
    arm, _, _ = add_arm_with_hand(plant, "arm", X_BASE)
    plant.Finalize()
    control_plant, tcp = make_arm_control_plant(X_BASE)
    # k_base = k_min: the first step does not change K. The textbook law (no Coriolis
    # feed-forward, no posture spring) so that the arm + controller energy is the storage.
    params = VicParams(k_base=[150.0] * 3, k_min=150.0, k_max=1500.0, nullspace_stiffness=0.0,
                       coriolis_compensation=False)
    vic = builder.AddSystem(VariableImpedanceController(control_plant, tcp, params, READY_POSITIONS,
                                                        tank=tank, period=DT))
    ctx = control_plant.CreateDefaultContext()
    control_plant.SetPositions(ctx, READY_POSITIONS)
    X0 = tcp.CalcPoseInWorld(ctx)
    target = pose_from_transform(RigidTransform(X0.rotation(), X0.translation() + [offset, 0, 0]))
    sweep = builder.AddSystem(SquareWave(0.1))
    builder.Connect(sweep.get_output_port(), vic.GetInputPort("Phi_K"))
    for name, value in dict(pose_target=target, x_reflex=target, F_ref=np.zeros(3),
                            gate=[1.0], contact_force=np.zeros(3)).items():
        builder.Connect(builder.AddSystem(ConstantVectorSource(np.asarray(value, float)))
                        .get_output_port(), vic.GetInputPort(name))
    builder.Connect(plant.get_state_output_port(arm), vic.GetInputPort("state"))
    builder.Connect(vic.GetOutputPort("torque"), plant.get_actuation_input_port(arm))
    if vic.supervised:
        builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(6))).get_output_port(),
                        vic.GetInputPort("wrench"))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_context, arm, READY_POSITIONS)
    vic_context = vic.GetMyContextFromRoot(context)
    energies, tanks = [], []

    def monitor(root):
        control_plant.SetPositions(ctx, plant.GetPositions(plant_context, arm))
        error = pose_error(target, tcp.CalcPoseInWorld(ctx).GetAsMatrix34())
        k = vic.GetOutputPort("stiffness").Eval(vic_context)
        energies.append(plant.EvalKineticEnergy(plant_context) + 0.5 * float(k @ (error * error)))
        if vic.supervised:
            tanks.append(vic.GetOutputPort("tank_energy").Eval(vic_context)[0])
        return EventStatus.Succeeded()

    simulator = Simulator(diagram, context)
    simulator.set_monitor(monitor)
    simulator.AdvanceTo(duration)
    bound = energies[0] + (tank.initial_energy if tank.enabled else EnergyTankConfig().initial_energy)
    return np.array(energies), bound, np.array(tanks)


def test_tank_bounds_the_stored_energy_under_a_fast_stiffness_sweep():
    tank = EnergyTankConfig(initial_energy=0.05, max_energy=0.1, min_energy=0.001)
    guarded, bound, level = stored_energy_under_sweep(tank)
    assert bound == pytest.approx(0.5 * 150.0 * 0.04 ** 2 + 0.05, rel=1e-3)
    assert guarded.max() <= bound * 1.01  # passivity: H(t) <= H(0) + E_tank(0)
    assert level.min() >= tank.min_energy - 1e-12 and level.max() <= tank.max_energy + 1e-12

    unguarded, _, _ = stored_energy_under_sweep(EnergyTankConfig(enabled=False,
                                                                 initial_energy=0.05,
                                                                 max_energy=0.1))
    assert unguarded.max() > 3.0 * bound  # the same sweep without the tank injects energy
