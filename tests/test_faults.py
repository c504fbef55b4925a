"""Fault injection: one test per fault of systems/faults.py — what the controllers do and what
the episode log records — and that a blown-up episode ends cleanly, in a process pool too."""

import concurrent.futures
import multiprocessing

import numpy as np
import pytest
import torch

from unireflex_drake.diagram import MakeUniReflexDiagram
from unireflex_drake.diagram import holding_networks as diagram_holding_networks
from unireflex_drake.evaluation import policy_episode
from unireflex_drake.networks import MlpChunkBackbone
from unireflex_drake.pose import pose_from_transform
from unireflex_drake.rollout import run_episode
from unireflex_drake.scenario import load_scenario
from unireflex_drake.station.bimanual_station import MakeBimanualStation
from unireflex_drake.systems.contact_gate import ContactGate, ContactGateParams
from unireflex_drake.systems.faults import WrenchFault, WrenchFaultConfig
from unireflex_drake.systems.policy_overrun import OverrunChunkPolicy
from unireflex_drake.systems.faults import PolicyOverrunConfig

SMALL = "controllers: {reflex: {hidden_dim: 32}}"
H = 0.001


def holding_networks(scenario, reflex: bool):
    """Untrained networks whose output statistics (σ = 1e-5) command both hands to stay where
    they start, from the chunk and from the reflex, with no reference force: a quiet episode in
    which only the injected fault happens."""
    torch.manual_seed(0)
    layout = MakeBimanualStation(scenario).layout
    poses = {arm: pose_from_transform(layout.initial_tcp_poses[arm]) for arm in ("left", "right")}
    return diagram_holding_networks(scenario, poses, {"left": 1.0, "right": 0.0}, 35, reflex,
                                    latent_dim=8, widths=(16,))


def episode(faults: str, duration: float, reflex: bool = True, extra: str = ""):
    scenario = load_scenario("wipe_incline_demo",
                             override=f"{{seed: 1, {SMALL}, faults: {faults}{extra}}}")
    diagram = MakeUniReflexDiagram(scenario, *holding_networks(scenario, reflex))
    return run_episode(diagram, duration, faults=scenario.faults), diagram


def record(log, kind):
    [r] = [r for r in log.faults if r["fault"] == kind]
    return r


# --- wrist wrench sensor -------------------------------------------------------------------------
def test_wrench_nan_holds_the_gate_and_trips_the_safe_stop():
    log, _ = episode("{wrench: {mode: nan, arm: right, start: 0.1, duration: 0.05}}", 0.25)
    assert log.status == "ok" and log.end_time == pytest.approx(0.25)
    trip = log.safety["right"]
    assert trip["limit"] == "cartesian_force" and trip["time"] == pytest.approx(0.1)
    assert np.isnan(trip["value"]) and log.safety["left"] is None
    assert record(log, "wrench")["samples"] == 50
    gate = record(log, "gate_nonfinite_wrench")
    assert (gate["arm"], gate["samples"], gate["first"]) == ("right", 50, pytest.approx(0.1))


@pytest.mark.parametrize("mode, samples", [("dropout", 30), ("spike", 2)])
def test_wrench_fault_is_logged(mode, samples):
    log, _ = episode(f"{{wrench: {{mode: {mode}, arm: left, start: 0.05, duration: 0.03, "
                     "spike_force: 50.0}}", 0.15)
    assert log.status == "ok"
    r = record(log, "wrench")
    assert r["samples"] == samples and r["first"] == pytest.approx(0.05)
    assert log.safety["left"] is None  # 50 N spikes: below the 100 N limit


def test_isolated_wrench_spikes_above_the_force_limit_do_not_trip():
    """One-step 300 N spikes every 20 ms: each is shorter than the safety's measurement window
    (a glitch, not a collision), so they are logged and ridden through."""
    log, _ = episode("{wrench: {mode: spike, arm: right, start: 0.06, duration: 0.1, "
                     "spike_force: 300.0}}", 0.15)
    assert log.safety["right"] is None and record(log, "wrench")["samples"] == 5


def gate_run(fz_of_t, n, params=None):
    """Steps a gate (hold mode) fed through a WrenchFault-free force profile; returns g (n,)."""
    gate = ContactGate(params or ContactGateParams(on_nonfinite_wrench="hold"))
    context = gate.CreateDefaultContext()
    g = np.empty(n)
    for k in range(n):
        context.SetTime(k * H)
        gate.GetInputPort("wrench").FixValue(context, [0, 0, 0, 0, 0, fz_of_t(k * H)])
        context.SetDiscreteState(gate.EvalUniquePeriodicDiscreteUpdate(context))
        g[k] = gate.GetOutputPort("gate").Eval(context)[0]
    return g


def faulty(mode, start, duration, base, **kw):
    """fz(t) as a WrenchFault of `mode` makes of a constant `base` press."""
    fault = WrenchFault(WrenchFaultConfig(mode=mode, start=start, duration=duration, **kw), H)
    context = fault.CreateDefaultContext()
    fault.GetInputPort("wrench").FixValue(context, [0, 0, 0, 0, 0, base])

    def fz(t):
        context.SetTime(t)
        return fault.GetOutputPort("wrench").Eval(context)[5]
    return fz


def test_dropout_shorter_than_debounce_off_keeps_the_gate_and_a_longer_one_ramps_it_down():
    p = ContactGateParams(on_nonfinite_wrench="hold")
    short = gate_run(faulty("dropout", 0.5, 0.03, 20.0), 800)
    assert short[499] == 1.0 and short[499:].min() == 1.0  # g never left 1
    long = gate_run(faulty("dropout", 0.5, 0.3, 20.0), 1100)
    assert long[499] == 1.0 and long[799] == 0.0  # released after debounce_off, ramped down
    assert np.abs(np.diff(long)).max() <= p.max_gate_step + 1e-12


def test_isolated_spikes_do_not_close_the_gate():
    g = gate_run(faulty("spike", 0.0, 1.0, 0.0, spike_force=200.0, spike_interval=0.02), 1000)
    assert g.max() == 0.0


# --- the slow policy ----------------------------------------------------------------------------
def overrun_policy(mode):
    torch.manual_seed(0)
    backbone = MlpChunkBackbone(obs_dim=35, latent_dim=8, widths=(16,))
    policy = OverrunChunkPolicy(backbone, 0.05, 4, 0.05, seed=0, task=None,
                                config=PolicyOverrunConfig(mode=mode, chunk=1, delay=0.1))
    return policy


@pytest.mark.parametrize("mode", ["late", "missing"])
def test_late_or_missing_chunk_keeps_the_previous_one_running(mode):
    from pydrake.systems.analysis import Simulator
    policy = overrun_policy(mode)  # P = 0.2 s, L = 0.05 s: chunk 1 due at 0.25 s
    simulator = Simulator(policy)
    context = simulator.get_mutable_context()
    policy.GetInputPort("observation").FixValue(context, np.linspace(-1, 1, 35))
    count = policy.GetOutputPort("chunk_count")
    simulator.AdvanceTo(0.1)
    chunk0 = policy.GetOutputPort("right.pose_target").Eval(context).copy()
    simulator.AdvanceTo(0.3)
    assert count.Eval(context)[0] == 1.0  # chunk 1 did not arrive at 0.25 s
    assert policy.GetOutputPort("step_in_chunk").Eval(context)[0] == 6  # chunk 0 runs on
    simulator.AdvanceTo(0.36)
    expected = {"late": ([0.25, 0.35], 2.0), "missing": ([0.25, -1.0], 1.0)}[mode]
    np.testing.assert_allclose(policy.GetOutputPort("overrun_log").Eval(context), expected[0])
    assert count.Eval(context)[0] == expected[1]
    simulator.AdvanceTo(0.46)
    assert count.Eval(context)[0] == expected[1] + 1  # chunk 2 at 0.45 s as scheduled
    assert np.all(np.isfinite(chunk0))


def test_overrun_in_the_diagram_is_logged():
    log, _ = episode("{policy_overrun: {mode: missing, chunk: 1}}", 0.95, reflex=False)
    assert log.status == "ok"
    assert record(log, "policy_overrun") == {"fault": "policy_overrun",
                                             "skipped_at": pytest.approx(0.9),
                                             "activated_at": None}


def test_overrun_needs_room_before_the_next_chunk():
    with pytest.raises(ValueError, match=r"policy_overrun\.delay = 0\.2 s.*0\.25 s must stay below"
                                         r" the chunk period 0\.2 s"):
        OverrunChunkPolicy(MlpChunkBackbone(obs_dim=35), 0.05, 4, 0.05, seed=0, task=None,
                           config=PolicyOverrunConfig(mode="late", delay=0.2))


# --- the reflex --------------------------------------------------------------------------------
# The reflex's outputs reach the VICs from t = 0 (the gates read the held board's weight as no
# contact: a load-compensated gate would not open before the wiper touches it).
EARLY_GATE = ", controllers: {ablation: ungated}"


@pytest.mark.parametrize("mode", ["nan", "out_of_range"])
def test_bad_reflex_output_trips_the_safe_stop(mode):
    log, diagram = episode(f"{{reflex_output: {{mode: {mode}, arm: left, start: 0.25, "
                           "duration: 0.05}}", 0.35, extra=EARLY_GATE)
    assert log.status == "ok"
    trip = log.safety["left"]
    assert trip["limit"] == "reflex_output" and trip["time"] == pytest.approx(0.25)
    assert record(log, "reflex_output")["samples"] == 50


# --- the simulator ------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["velocity", "nan"])
def test_contact_blowup_ends_the_episode_cleanly(mode):
    log, _ = episode(f"{{contact_blowup: {{enabled: true, time: 0.05, object: wiper, mode: {mode}}}}}",
                     0.3, reflex=False)
    assert log.status == "sim_blowup" and log.end_time < 0.1
    assert record(log, "contact_blowup")["object"] == "wiper"
    assert "episode ended: sim_blowup" in log.events[-1]
    assert len(log.arrays["time"]) == len(log.arrays["gripper"]) >= 5
    if mode == "velocity":
        assert "above faults.blowup_velocity = 100" in log.message


def test_a_blown_up_held_object_is_caught_through_the_arm_that_holds_it():
    """The held board ejected at 150 m/s: the grasp's constraint takes its velocity below
    blowup_velocity within one step and passes it to the left arm (76 rad/s at a wrist joint,
    30× the Panda's limit). The fault campaign found the episode that went on as "ok"."""
    blowup = "{contact_blowup: {enabled: true, time: 0.1, object: board, speed: 150.0}"
    log, _ = episode(blowup + "}", 0.3, reflex=False)
    assert log.status == "sim_blowup" and log.end_time == pytest.approx(0.11)
    assert "left arm joint" in log.message and "faults.blowup_joint_velocity = 20" in log.message
    log, _ = episode(blowup + ", blowup_joint_velocity: 1000.0}", 0.3, reflex=False)
    assert log.status == "ok"  # what the velocity rule alone saw


def test_a_blown_up_episode_never_stops_a_process_pool():
    jobs = [("wipe_incline", "{faults: {contact_blowup: {enabled: true, time: 0.05}}}"),
            ("wipe_incline", "{faults: {contact_blowup: {enabled: true, time: 0.05, mode: nan}}}"),
            ("wipe_incline", None)]
    with concurrent.futures.ProcessPoolExecutor(
            2, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = list(pool.map(policy_episode, *zip(*jobs), ["dp"] * 3, [0.2] * 3, [None] * 3))
    assert [r["status"] for r in results] == ["sim_blowup", "sim_blowup", "ok"]
    assert results[2]["end_time"] == pytest.approx(0.2)
