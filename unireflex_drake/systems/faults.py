"""Fault injection: scenario options (``faults:``, all off by default), the blocks that inject
them, and what each one does to the controllers. Every injected fault keeps a record in its
block's state (``fault_log``: [samples affected, first time, last time]) for the episode log.

| fault | option | injected | what the controllers do (tested) |
|---|---|---|---|
| wrench NaN | ``wrench: {mode: nan}`` | the arm's wrist wrench is NaN in [start, start+duration) | the gate holds its state and counts the samples; the VIC's Cartesian force check trips the safe stop (``cartesian_force``, value NaN); the reflex's feedback reads 0 for those samples |
| wrench dropout | ``wrench: {mode: dropout}`` | the wrench reads 0 (the driver's "no sample") | a dropout shorter than the gate's ``debounce_off`` keeps g; a longer one releases contact and ramps g down (slope-bounded) |
| wrench spikes | ``wrench: {mode: spike}`` | +``spike_force`` N along z for one plant step every ``spike_interval`` s | the gate's filter and debounce reject isolated spikes, and so does the safe stop's ``measurement_window`` (a one-step reading above ``safety.cartesian_force`` is a glitch, not a collision) |
| inference overrun | ``policy_overrun: {mode: late / missing}`` | chunk ``chunk`` takes effect ``delay`` s after t + L, or never | the previous chunk keeps running (its last action held past T_slow); ``overrun_log`` of ``chunk_policy`` |
| reflex NaN / out of range | ``reflex_output: {mode: nan / out_of_range}`` | the arm's x_reflex/F_ref/Φ_K NaN, or Φ_K = ``phi_value`` and ‖F_ref‖ = ``force_value`` | the VIC runs the Phase I law on NaN, clips Φ_K and F_ref, and trips the stop (``reflex_output``) while g > 0 |
| contact blow-up | ``contact_blowup: {enabled: true}`` | at ``time`` the rollout gives ``object`` the velocity a solver blow-up leaves (``speed`` m/s, or NaN) | ``rollout.run_episode`` detects it (velocity above ``blowup_velocity``, an arm joint above ``blowup_joint_velocity``, a non-finite state, or an error from the step), ends the episode and reports ``sim_blowup`` — never raises |
"""


import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import LeafSystem

ARMS = ("left", "right")
WRENCH_MODES = ("none", "nan", "dropout", "spike")
REFLEX_MODES = ("none", "nan", "out_of_range")
OVERRUN_MODES = ("none", "late", "missing")
BLOWUP_MODES = ("velocity", "nan")
LOG_SIZE = 3  # [samples affected, first time, last time]


def _check(ok: bool, name: str, value, expected: str):
    if not ok:
        raise ValueError(f"faults.{name} = {value!r}; expected {expected}")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _check_window(section: str, arm: str, start, duration):
    _check(arm in ARMS, f"{section}.arm", arm, f"one of {ARMS}")
    _check(_is_number(start) and start >= 0, f"{section}.start", start, "a time >= 0 s")
    _check(_is_number(duration) and duration > 0, f"{section}.duration", duration,
           "a duration > 0 s")


@dataclass
class WrenchFaultConfig:
    """A wrist force/torque sensor fault on one arm."""

    # "none", "nan" (NaN readings), "dropout" (zero readings) or "spike" (one-step spikes).
    mode: str = "none"
    # The arm whose sensor fails.
    arm: str = "right"
    # Window of the fault [s].
    start: float = 0.5
    duration: float = 0.1
    # "spike": force added along world z for one plant step [N], and the time between spikes [s].
    spike_force: float = 200.0
    spike_interval: float = 0.02

    def __post_init__(self):
        _check(self.mode in WRENCH_MODES, "wrench.mode", self.mode, f"one of {WRENCH_MODES}")
        _check_window("wrench", self.arm, self.start, self.duration)
        _check(_is_number(self.spike_force), "wrench.spike_force", self.spike_force,
               "a finite force [N]")
        _check(_is_number(self.spike_interval) and self.spike_interval > 0,
               "wrench.spike_interval", self.spike_interval, "a time > 0 s")


@dataclass
class ReflexOutputFaultConfig:
    """A reflex network fault on one arm's outputs."""

    # "none", "nan" (x_reflex, F_ref, Φ_K all NaN) or "out_of_range" (Φ_K and F_ref).
    mode: str = "none"
    arm: str = "right"
    start: float = 0.5
    duration: float = 0.1
    # "out_of_range": Φ_K = phi_value on all axes, F_ref = (0, 0, −force_value) [N].
    phi_value: float = 3.0
    force_value: float = 500.0

    def __post_init__(self):
        _check(self.mode in REFLEX_MODES, "reflex_output.mode", self.mode, f"one of {REFLEX_MODES}")
        _check_window("reflex_output", self.arm, self.start, self.duration)
        _check(_is_number(self.phi_value), "reflex_output.phi_value", self.phi_value,
               "a finite number")
        _check(_is_number(self.force_value), "reflex_output.force_value", self.force_value,
               "a finite force [N]")


@dataclass
class PolicyOverrunConfig:
    """A slow-policy inference overrun: one chunk comes late, or never."""

    # "none", "late" (chunk takes effect `delay` after t + L) or "missing" (it never does).
    mode: str = "none"
    # Index of the chunk (sampled at chunk · P; chunk 0 is the initial one and cannot overrun).
    chunk: int = 1
    # "late": extra delay [s]; latency + delay must stay below the chunk period.
    delay: float = 0.2

    def __post_init__(self):
        _check(self.mode in OVERRUN_MODES, "policy_overrun.mode", self.mode,
               f"one of {OVERRUN_MODES}")
        _check(isinstance(self.chunk, int) and not isinstance(self.chunk, bool) and self.chunk >= 1,
               "policy_overrun.chunk", self.chunk, "an integer >= 1")
        _check(_is_number(self.delay) and self.delay > 0, "policy_overrun.delay", self.delay,
               "a delay > 0 s")


@dataclass
class ContactBlowupConfig:
    """A contact solver blow-up, injected between two rollout slices."""

    enabled: bool = False
    # When [s], and which task object ("" = the layout's first object).
    time: float = 0.2
    object: str = ""
    # "velocity": the object's velocity becomes `speed` m/s upward (ejected); "nan": NaN.
    mode: str = "velocity"
    speed: float = 1000.0

    def __post_init__(self):
        _check(isinstance(self.enabled, bool), "contact_blowup.enabled", self.enabled, "true/false")
        _check(_is_number(self.time) and self.time >= 0, "contact_blowup.time", self.time,
               "a time >= 0 s")
        _check(isinstance(self.object, str), "contact_blowup.object", self.object, "a name")
        _check(self.mode in BLOWUP_MODES, "contact_blowup.mode", self.mode, f"one of {BLOWUP_MODES}")
        _check(_is_number(self.speed) and self.speed > 0, "contact_blowup.speed", self.speed,
               "a speed > 0 m/s")


@dataclass
class FaultConfig:
    """Injected faults (all off by default) and the rollout's blow-up detection."""

    wrench: WrenchFaultConfig = field(default_factory=WrenchFaultConfig)
    reflex_output: ReflexOutputFaultConfig = field(default_factory=ReflexOutputFaultConfig)
    policy_overrun: PolicyOverrunConfig = field(default_factory=PolicyOverrunConfig)
    contact_blowup: ContactBlowupConfig = field(default_factory=ContactBlowupConfig)
    # A generalized velocity above this ends the episode as a simulator blow-up [m/s or rad/s]
    # (always checked by rollout.run_episode, injected or not).
    blowup_velocity: float = 100.0
    # An arm joint faster than this also ends the episode as a blow-up [rad/s]: ~8× the
    # Panda's joint speed limits (2.2–2.6 rad/s), which no motor reaches; a blown-up body held in
    # a hand passes its velocity to the arm through the grasp's constraint (traced: a socket
    # ejected at 217 m/s leaves itself below blowup_velocity and both arms at 24–36 rad/s). The
    # plant models no motor speed limit, so an untrained policy's jerk (a wrist spun to 33 rad/s
    # under its clamped torque) ends as sim_blowup too: a state no Panda reaches.
    blowup_joint_velocity: float = 20.0
    # Wall-clock limit of one episode [s] (0 = none): a slow-down ends it as "timeout".
    max_wall_time: float = 0.0
    # Observe each arm's torque at every plant step (``actuation_monitor.ActuationMonitor``,
    # exported as ``{arm}.actuation_monitor``): what a fault campaign checks.
    monitor_actuation: bool = False

    def __post_init__(self):
        for part in (self.wrench, self.reflex_output, self.policy_overrun, self.contact_blowup):
            part.__post_init__()
        _check(_is_number(self.blowup_velocity) and self.blowup_velocity > 0, "blowup_velocity",
               self.blowup_velocity, "a speed > 0")
        _check(_is_number(self.blowup_joint_velocity) and self.blowup_joint_velocity > 0,
               "blowup_joint_velocity", self.blowup_joint_velocity, "a joint speed > 0 rad/s")
        _check(_is_number(self.max_wall_time) and self.max_wall_time >= 0, "max_wall_time",
               self.max_wall_time, "a time >= 0 s (0 = none)")
        _check(isinstance(self.monitor_actuation, bool), "monitor_actuation",
               self.monitor_actuation, "true/false")

    @property
    def any_injected(self) -> bool:
        return (self.wrench.mode != "none" or self.reflex_output.mode != "none"
                or self.policy_overrun.mode != "none" or self.contact_blowup.enabled)


class _WindowFault(LeafSystem):
    """Base: a fault active on [start, start + duration), counted by a periodic update."""

    def __init__(self, start: float, duration: float, period: float):
        super().__init__()
        self._start, self._end, self._period = float(start), float(start + duration), float(period)
        self._log = self.DeclareDiscreteState(np.array([0.0, -1.0, -1.0]))
        self.DeclareVectorOutputPort(
            "fault_log", LOG_SIZE,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._log).value()),
            {self.discrete_state_ticket(self._log)})
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._count)

    def _in_window(self, t: float) -> bool:
        eps = 1e-9 * self._period
        return self._start - eps <= t < self._end - eps

    def active(self, t: float) -> bool:
        return self._in_window(t)

    def _count(self, context, discrete_state):
        t = context.get_time()
        if self.active(t):
            n, first, _ = context.get_discrete_state(self._log).value().tolist()
            discrete_state.get_mutable_vector(self._log).SetFromVector(
                [n + 1.0, first if n > 0 else t, t])


class WrenchFault(_WindowFault):
    """A wrist wrench sensor fault (see the module table).

    .. pydrake_system::

        name: wrench_fault
        input_ports:
        - wrench
        output_ports:
        - wrench
        - wrench_finite
        - fault_log

    ``wrench`` is the faulty reading; ``wrench_finite`` the same with non-finite entries read
    as 0 (for the reflex, which refuses non-finite feedback); ``fault_log`` counts the plant
    steps it affected.
    """

    def __init__(self, config: WrenchFaultConfig, period: float, name: str = "wrench_fault"):
        super().__init__(config.start, config.duration, period)
        self.set_name(name)
        self._cfg = config
        self._in = self.DeclareVectorInputPort("wrench", 6)
        self.DeclareVectorOutputPort("wrench", 6, self._calc)
        self.DeclareVectorOutputPort(
            "wrench_finite", 6, lambda c, o: o.SetFromVector(
                np.nan_to_num(self.GetOutputPort("wrench").Eval(c), nan=0.0, posinf=0.0,
                              neginf=0.0)))

    def active(self, t: float) -> bool:
        if not self._in_window(t):
            return False
        if self._cfg.mode != "spike":
            return True
        k = round((t - self._start) / self._cfg.spike_interval)
        return abs(t - (self._start + k * self._cfg.spike_interval)) < 0.5 * self._period

    def _calc(self, context, output):
        w = self._in.Eval(context)
        if not self.active(context.get_time()):
            output.SetFromVector(w)
        elif self._cfg.mode == "nan":
            output.SetFromVector(np.full(6, np.nan))
        elif self._cfg.mode == "dropout":
            output.SetFromVector(np.zeros(6))
        else:  # spike
            w = np.array(w)
            w[5] += self._cfg.spike_force
            output.SetFromVector(w)


class ReflexOutputFault(_WindowFault):
    """A fault on one arm's reflex outputs (see the module table).

    .. pydrake_system::

        name: reflex_output_fault
        input_ports:
        - x_reflex
        - F_ref
        - Phi_K
        output_ports:
        - x_reflex
        - F_ref
        - Phi_K
        - fault_log
    """

    def __init__(self, config: ReflexOutputFaultConfig, period: float,
                 name: str = "reflex_output_fault"):
        super().__init__(config.start, config.duration, period)
        self.set_name(name)
        self._cfg = config
        for port, size in (("x_reflex", 9), ("F_ref", 3), ("Phi_K", 3)):
            source = self.DeclareVectorInputPort(port, size)
            self.DeclareVectorOutputPort(
                port, size, lambda c, o, port=port, source=source: o.SetFromVector(
                    self._faulty(c, port, source.Eval(c))))

    def _faulty(self, context, port: str, value: np.ndarray) -> np.ndarray:
        if not self.active(context.get_time()):
            return value
        if self._cfg.mode == "nan":
            return np.full(value.size, np.nan)
        if port == "Phi_K":
            return np.full(3, self._cfg.phi_value)
        if port == "F_ref":
            return np.array([0.0, 0.0, -self._cfg.force_value])
        return value


def fault_record(kind: str, log) -> dict | None:
    """The episode-log record of a ``fault_log`` vector; None if the fault never acted."""
    n, first, last = (float(x) for x in log)
    if n <= 0:
        return None
    return {"fault": kind, "samples": int(n), "first": first, "last": last}
