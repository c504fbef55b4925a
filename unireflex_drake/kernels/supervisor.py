"""The VIC's supervisor, compiled: the torque clamp and rate limiter, the safety limits' checks,
the safe stop's latch and the energy tank's bookkeeping (``systems/safety_limits.py`` has the
limits and their sources, ``systems/energy_tank.py`` the tank).

``limit_torque`` runs inside the law's output (no delay); ``update`` at every plant step, on
the command the law computed for that step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .energy_tank import tank_update
from .layout import Layout

# The supervisor's discrete state.
SUPERVISOR = Layout(primed=1,  # 1.0 once the first update has run (the limiter then has a τ)
                    tau=7,  # torque output at the last update [N m]
                    force_time=1,  # how long ‖wrist force‖ has exceeded its bound [s]
                    clamp_time=1,  # how long the torque clamp has saturated without a break [s]
                    speed_time=1,  # how long a TCP speed has exceeded its bound [s]
                    hold=9,  # the TCP pose latched at the trip: the safe stop's target
                    energy=1,  # tank energy [J]
                    k=3)  # translational stiffness of the last step (the tank's k⁻) [N/m]
# The ``command`` port: the law's requests, which the supervisor checks, and the torque out.
COMMAND = Layout(tau_request=7,  # τ of the law before any clamp [N m]
                 k_request=6,  # requested diag K [rotational (3); translational (3)], unbounded
                 k=6,  # applied diag K (bounds, tank)
                 d_request=6,  # diag of D = 2ζ√(KΛ) before the damping bound
                 speed=1, omega=1,  # TCP translational [m/s] and rotational [rad/s] speed
                 pose=9,  # TCP pose
                 tank_cost=1, dissipated=1,  # this step's stiffness energy cost, damping loss [J]
                 reflex_fault=1, reflex_value=1, reflex_limit=1,  # reflex output fault: flag, value, bound
                 backlog=1,  # max |clamped τ − output τ|: how far the rate limiter lags [N m]
                 tau=7)  # the torque output: clamped, rate limited [N m]
# The safe stop's record (``safety_limits.decode_status``); ``tripped`` is its own state group.
TRIP = Layout(code=1, time=1, value=1, threshold=1, index=1)
# The limits, in one vector (built by VariableImpedanceController from SafetyLimits).
LIMITS = Layout(safety=1, tank=1, period=1, joint_torque=7, tau_bound=7, torque_rate=1,
                saturation_window=1, cartesian_force=1, ee_velocity=2, measurement_window=1,
                stiffness=2, damping=2, max_energy=1)
# Trip codes (safety_limits.CODE): the order of safety_limits.LIMITS.
JOINT_TORQUE, TORQUE_RATE, CARTESIAN_FORCE, EE_VELOCITY, STIFFNESS, DAMPING, REFLEX_OUTPUT = range(1, 8)

_S_PRIMED, _S_TAU, _S_HOLD = SUPERVISOR.offset("primed"), SUPERVISOR.offset("tau"), SUPERVISOR.offset("hold")
_S_FORCE_TIME, _S_CLAMP_TIME = SUPERVISOR.offset("force_time"), SUPERVISOR.offset("clamp_time")
_S_SPEED_TIME, _S_ENERGY, _S_K = SUPERVISOR.offset("speed_time"), SUPERVISOR.offset("energy"), SUPERVISOR.offset("k")
_M_SAFETY, _M_TANK, _M_PERIOD = LIMITS.offset("safety"), LIMITS.offset("tank"), LIMITS.offset("period")
_M_JOINT_TORQUE, _M_TAU_BOUND = LIMITS.offset("joint_torque"), LIMITS.offset("tau_bound")
_M_TORQUE_RATE, _M_SATURATION_WINDOW = LIMITS.offset("torque_rate"), LIMITS.offset("saturation_window")
_M_CARTESIAN_FORCE, _M_EE_VELOCITY = LIMITS.offset("cartesian_force"), LIMITS.offset("ee_velocity")
_M_MEASUREMENT_WINDOW, _M_STIFFNESS = LIMITS.offset("measurement_window"), LIMITS.offset("stiffness")
_M_DAMPING, _M_MAX_ENERGY = LIMITS.offset("damping"), LIMITS.offset("max_energy")
_TAU_REQ, _K_REQ, _D_REQ = COMMAND.offset("tau_request"), COMMAND.offset("k_request"), COMMAND.offset("d_request")
_SPEED, _OMEGA, _POSE, _K = COMMAND.offset("speed"), COMMAND.offset("omega"), COMMAND.offset("pose"), COMMAND.offset("k")
_FAULT, _FAULT_VALUE, _FAULT_LIMIT = COMMAND.offset("reflex_fault"), COMMAND.offset("reflex_value"), COMMAND.offset("reflex_limit")
_BACKLOG, _COST, _DISSIPATED, _TAU = COMMAND.offset("backlog"), COMMAND.offset("tank_cost"), COMMAND.offset("dissipated"), COMMAND.offset("tau")


@njit(cache=True)
def limit_torque(tau_bound, rate_step, rate_limited, tau, supervisor, out):
    """Writes into `out` (n,) τ clamped to ±tau_bound, then (`rate_limited`, once primed)
    moved at most `rate_step` from the last output (libfranka's ``limitRate``); returns the
    backlog max |clamped − out|, how far the limiter lags the command."""
    n = tau.shape[0]
    for i in range(n):
        out[i] = min(max(tau[i], -tau_bound[i]), tau_bound[i])
    backlog = 0.0
    if rate_limited and supervisor[_S_PRIMED] > 0.5:
        for i in range(n):
            prev = supervisor[_S_TAU + i]
            limited = min(max(out[i], prev - rate_step), prev + rate_step)
            backlog = max(backlog, abs(limited - out[i]))
            out[i] = limited
    return backlog


@njit(cache=True)
def _first_violation(limits, c, s, norm):
    """(code, value, threshold, index) of the first limit exceeded, code 0 if none (`c`: the
    command, `s`: the state with this step's timers, `norm`: ‖wrist force‖)."""
    tau_req, k_req, d_req, speed_at, omega_at = _TAU_REQ, _K_REQ, _D_REQ, _SPEED, _OMEGA
    fault_at, fault_value_at, fault_limit_at, backlog_at = _FAULT, _FAULT_VALUE, _FAULT_LIMIT, _BACKLOG
    period = limits[_M_PERIOD]
    if c[fault_at] > 0.5:
        return REFLEX_OUTPUT, c[fault_value_at], c[fault_limit_at], -1
    if not math.isfinite(norm) or s[_S_FORCE_TIME] > limits[_M_MEASUREMENT_WINDOW] + 1e-9 * period:
        return CARTESIAN_FORCE, norm, limits[_M_CARTESIAN_FORCE], -1
    window = limits[_M_SATURATION_WINDOW] + 1e-9 * period
    if s[_S_CLAMP_TIME] > window:
        best, worst = 0, -1.0
        for i in range(7):
            ratio = abs(c[tau_req + i]) / limits[_M_JOINT_TORQUE + i]
            if ratio > worst:
                best, worst = i, ratio
        return JOINT_TORQUE, abs(c[tau_req + best]), limits[_M_JOINT_TORQUE + best], best
    if c[backlog_at] > limits[_M_TORQUE_RATE] * window:
        best, worst = 0, -1.0
        for i in range(7):
            bound = limits[_M_TAU_BOUND + i]
            clamped = min(max(c[tau_req + i], -bound), bound)
            rate = abs(clamped - s[_S_TAU + i]) / period
            if rate > worst:
                best, worst = i, rate
        return TORQUE_RATE, worst, limits[_M_TORQUE_RATE], best
    if s[_S_SPEED_TIME] > limits[_M_MEASUREMENT_WINDOW] + 1e-9 * period:
        if c[speed_at] > limits[_M_EE_VELOCITY]:
            return EE_VELOCITY, c[speed_at], limits[_M_EE_VELOCITY], 0
        if c[omega_at] > limits[_M_EE_VELOCITY + 1]:
            return EE_VELOCITY, c[omega_at], limits[_M_EE_VELOCITY + 1], 1
    for code, values in ((STIFFNESS, k_req), (DAMPING, d_req)):
        bounds = _M_STIFFNESS if code == STIFFNESS else _M_DAMPING
        for i in range(6):
            bound = limits[bounds + 1] if i < 3 else limits[bounds]  # [translational, rotational]
            if c[values + i] > bound:
                return code, c[values + i], bound, i
    return 0, 0.0, 0.0, -1


@njit(cache=True)
def update(limits, supervisor, tripped, c, wrench, t, supervisor_out, trip_out):
    """Writes the supervisor state after a plant step at time t into `supervisor_out` and, if
    the safe stop trips at this step, its record into `trip_out` (TRIP.size,); returns whether
    it tripped now. `c`: the step's command (COMMAND); `wrench` (6, [τ; f]): the wrist's
    (‖f‖ NaN if not finite); `tripped` (1,): the latch's state."""
    norm = math.sqrt(wrench[3] * wrench[3] + wrench[4] * wrench[4] + wrench[5] * wrench[5])
    tripped = tripped[0] > 0.5
    tau_req, speed_at, omega_at, pose_at = _TAU_REQ, _SPEED, _OMEGA, _POSE
    cost_at, dissipated_at, k_at, tau_at = _COST, _DISSIPATED, _K, _TAU
    s = supervisor_out
    s[:] = supervisor
    tripped_now = False
    dt = limits[_M_PERIOD]
    if limits[_M_SAFETY] > 0.5:
        over = False
        for i in range(7):
            if abs(c[tau_req + i]) > limits[_M_JOINT_TORQUE + i]:
                over = True
        s[_S_CLAMP_TIME] = s[_S_CLAMP_TIME] + dt if over else 0.0
        s[_S_FORCE_TIME] = s[_S_FORCE_TIME] + dt if norm > limits[_M_CARTESIAN_FORCE] else 0.0
        over = (c[speed_at] > limits[_M_EE_VELOCITY] or c[omega_at] > limits[_M_EE_VELOCITY + 1])
        s[_S_SPEED_TIME] = s[_S_SPEED_TIME] + dt if over else 0.0
        if not tripped:
            code, value, threshold, index = _first_violation(limits, c, s, norm)
            if code > 0:
                trip_out[0], trip_out[1], trip_out[2] = code, t, value
                trip_out[3], trip_out[4] = threshold, index
                s[_S_HOLD:_S_HOLD + 9] = c[pose_at:pose_at + 9]
                tripped_now = True
    if limits[_M_TANK] > 0.5:
        s[_S_ENERGY] = tank_update(s[_S_ENERGY], c[cost_at], c[dissipated_at],
                                      limits[_M_MAX_ENERGY])
        s[_S_K:_S_K + 3] = c[k_at + 3:k_at + 6]
    s[_S_PRIMED] = 1.0
    s[_S_TAU:_S_TAU + 7] = c[tau_at:tau_at + 7]
    return tripped_now
