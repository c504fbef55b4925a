"""The accepted range of every number in a scenario: what "huge", "negative" or "NaN" means.

The sections' own checks (their ``__post_init__``) test how values relate (force_off < force_on,
a plug that fits its hole, a period that is a whole number of plant steps); this table bounds
each number on its own, by its key, to a physically meaningful range, so that a scenario file
with ``duration: 1e9``, a board of 1e6 m, ``passes: 100000`` or ``.nan`` is refused by name at
load, before any diagram is built. NaN is refused everywhere, inf wherever the range is finite.

Keys are dotted paths (``wipe_incline.board_size``; a dict's entries are ``….durations.reach``);
the first pattern (``fnmatch``) that matches a key gives its range. A key that matches none is
held to FALLBACK; tests/test_scenario_limits.py asserts that no key of a shipped scenario does.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from fnmatch import fnmatchcase
from typing import Any, Iterator

INF = math.inf


@dataclass(frozen=True)
class Range:
    """lo ≤ value ≤ hi (lo excluded with `open_lo`), in `unit`."""

    lo: float
    hi: float
    unit: str = ""
    open_lo: bool = False

    def __contains__(self, value: float) -> bool:
        above = value > self.lo if self.open_lo else value >= self.lo
        return above and value <= self.hi

    def __str__(self) -> str:
        text = f"{'(' if self.open_lo else '['}{_show(self.lo)}, {_show(self.hi)}]"
        return f"{text} {self.unit}" if self.unit else text


def _r(lo, hi, unit="", open_lo=False) -> Range:
    return Range(lo, hi, unit, open_lo)


SECONDS, METRES = "s", "m"
POSITIVE_TIME = _r(0, 3600, SECONDS, open_lo=True)
TIME = _r(0, 3600, SECONDS)
FORCE = _r(0, 5000, "N")
SIGNED_FORCE = _r(-5000, 5000, "N")
LENGTH = _r(0, 2, METRES)
POSITION = _r(-2, 2, METRES)

# (key pattern, range), the first match wins: specific keys before the general suffixes.
RANGES: tuple[tuple[str, Range | None], ...] = (
    # counts
    ("seed", _r(0, 2**32 - 1)),
    ("teleop.passes", _r(1, 100)),
    ("*.strip.bins", _r(1, 10_000)),
    ("wipe_curve.segments", _r(1, 1000)),
    ("peel_note.bond_grid", _r(1, 100)),
    ("controllers.reflex.hidden_dim", _r(1, 8192)),
    ("controllers.policy.execute_steps", _r(1, 1000)),
    ("faults.policy_overrun.chunk", _r(1, 1_000_000)),
    # times [s]
    ("duration", POSITIVE_TIME),
    ("station.time_step", _r(0, 0.1, SECONDS, open_lo=True)),
    ("*period", _r(0, 10, SECONDS, open_lo=True)),
    ("*.durations.*", _r(0, 600, SECONDS, open_lo=True)),
    ("controllers.policy.latency", _r(0, 10, SECONDS)),
    ("controllers.gate.debounce_*", _r(0, 60, SECONDS)),
    ("controllers.gate.ramp_time", _r(0, 60, SECONDS)),
    ("controllers.gate.filter_time_constant", _r(0, 10, SECONDS)),
    ("controllers.gate.grasp_settle", _r(0, 60, SECONDS)),
    ("controllers.gate.arm_after", TIME),
    ("*_window", _r(0, 60, SECONDS)),
    ("*.disturbance.delay", TIME),
    ("faults.max_wall_time", _r(0, 86_400, SECONDS)),
    ("faults.wrench.spike_interval", _r(0, 10, SECONDS, open_lo=True)),
    ("faults.policy_overrun.delay", _r(0, 10, SECONDS)),
    ("faults.*.start", TIME),
    ("faults.*.duration", TIME),
    ("faults.contact_blowup.time", TIME),
    ("*_time", TIME),
    # lengths and positions [m]
    ("station.arm_base_y", _r(0, 1, METRES)),
    ("station.keypoint_noise_std", _r(0, 0.5, METRES)),
    ("tcp_bias.magnitude", _r(0, 0.1, METRES)),
    ("wipe_curve.radius", _r(0, 10, METRES, open_lo=True)),
    ("*_size", _r(0, 2, METRES, open_lo=True)),
    ("*_jitter", _r(0, 0.5, METRES)),
    ("*_center", POSITION),
    ("*.apex", POSITION),
    ("*xy", POSITION),
    ("*.point", POSITION),
    ("*.line_y", POSITION),
    ("flip_chip_box.start_offset", POSITION),
    ("*.hold_inset", LENGTH),
    ("peel_note.tab_lift_success", LENGTH),
    ("plug_charger.push_depth_range", LENGTH),
    ("flip_chip_box.push_lead_range", LENGTH),
    ("flip_chip_box.push_height_range", _r(0, 1)),  # fractions of the box height
    ("*_success", _r(0, 1)),  # coverage_success, insertion_success: fractions
    ("*_range", _r(0, 10, open_lo=True)),  # speed and pull scales
    # masses [kg], angles [deg]
    ("*mass", _r(0, 100, "kg", open_lo=True)),
    ("*_deg", _r(-360, 360, "deg")),
    # forces [N], torques [N m]
    ("*.disturbance.force", SIGNED_FORCE),
    ("*.disturbance.torque", _r(-1000, 1000, "N m")),
    ("controllers.vic.reflex_force_margin", _r(0, INF, "N")),  # inf: unbounded
    ("faults.wrench.spike_force", _r(-10_000, 10_000, "N")),
    ("faults.reflex_output.force_value", _r(-10_000, 10_000, "N")),
    ("faults.reflex_output.phi_value", _r(-1000, 1000)),
    ("controllers.safety.joint_torque", _r(0, 1000, "N m", open_lo=True)),
    ("controllers.safety.torque_rate", _r(0, 1e6, "N m/s", open_lo=True)),
    ("*force*", FORCE),  # target/contact/trigger forces, gate thresholds, limits, bands
    ("teleop.contact_threshold", FORCE),
    # gains, materials
    ("station.pd_stiffness", _r(0, 1e6, "N m/rad")),
    ("station.pd_damping", _r(0, 1e5, "N m s/rad")),
    ("controllers.vic.k_*", _r(0, 1e5, "N/m (N m/rad)")),
    ("controllers.vic.damping_ratio", _r(0, 10)),
    ("controllers.vic.torque_limit_scale", _r(0, 1, open_lo=True)),
    ("controllers.vic.nullspace_*", _r(0, 1e4, "N m/rad (N m s/rad)")),
    ("controllers.safety.stiffness", _r(0, 1e5, "N/m (N m/rad)", open_lo=True)),
    ("controllers.safety.damping", _r(0, 1e4, "N s/m (N m s/rad)", open_lo=True)),
    ("controllers.safety.ee_velocity", _r(0, 100, "m/s (rad/s)", open_lo=True)),
    ("controllers.gate.axis_weights", _r(0, 1000)),
    ("controllers.energy_tank.*_energy", _r(0, 1e4, "J")),
    ("*.adhesive.stiffness", _r(0, 1e6, "N/m", open_lo=True)),
    ("*.adhesive.damping", _r(0, 1e4, "N s/m")),
    ("*_modulus", _r(0, 1e10, "Pa", open_lo=True)),
    ("plug_charger.dissipation", _r(0, 1e4, "s/m")),
    ("*friction", _r(0, 10)),
    # dimensionless and the remaining lengths
    ("teleop.press_depth_variation", _r(0, 1)),
    ("teleop.force_feedback.gain", _r(0, 1, "m/(N s)")),
    ("teleop.label_epsilon", _r(0, 1, open_lo=True)),
    ("*.operator.speed", _r(0, 10, open_lo=True)),
    ("*.operator.press_scale", _r(0, 10, open_lo=True)),
    ("tcp_bias.direction", _r(-1000, 1000)),
    ("flip_chip_box.rest_speed", _r(0, 10, "m/s")),
    ("faults.contact_blowup.speed", _r(0, 1e6, "m/s", open_lo=True)),
    ("faults.blowup_velocity", _r(0, 1e6, "m/s (rad/s)", open_lo=True)),
    ("faults.blowup_joint_velocity", _r(0, 1e6, "rad/s", open_lo=True)),
    ("plug_charger.*", LENGTH),  # depths, clearances, heights, aim error
    ("peel_note.*", LENGTH),
    ("flip_chip_box.*", LENGTH),
    ("teleop.*", LENGTH),
    ("*.operator.*", LENGTH),  # line offset, waviness
    ("*.strip.*", LENGTH),
    ("*", None),  # FALLBACK
)
FALLBACK = _r(-1e6, 1e6)


def numbers(obj: Any, prefix: str = "") -> Iterator[tuple[str, str, float]]:
    """(key, shown key, value) of every number in a dataclass tree; shown keys index lists."""
    for f in dataclasses.fields(obj):
        value, key = getattr(obj, f.name), prefix + f.name
        if dataclasses.is_dataclass(value):
            yield from numbers(value, key + ".")
        elif isinstance(value, (list, tuple)):
            for i, item in enumerate(value):
                if _is_number(item):
                    yield key, f"{key}[{i}]", item
        elif isinstance(value, dict):
            for name, item in value.items():
                if _is_number(item):
                    yield f"{key}.{name}", f"{key}.{name}", item
        elif _is_number(value):
            yield key, key, value


@functools.lru_cache(maxsize=None)
def range_of(key: str) -> tuple[Range, bool]:
    """(the accepted range of `key`, whether the table declares one)."""
    for pattern, accepted in RANGES:
        if fnmatchcase(key, pattern):
            return (FALLBACK, False) if accepted is None else (accepted, True)
    return FALLBACK, False


def check_finite(scenario) -> None:
    """ValueError naming the first NaN (anywhere) or inf (where its range is finite)."""
    for key, shown, value in numbers(scenario):
        accepted, _ = range_of(key)
        if isinstance(value, float) and (math.isnan(value) or (
                math.isinf(value) and value not in accepted)):  # (an int is always finite)
            raise ValueError(f"scenario {shown} = {value!r} is not a finite number; accepted "
                             f"range {accepted}")


def check_ranges(scenario) -> None:
    """ValueError naming the first number outside its accepted range (and the range)."""
    for key, shown, value in numbers(scenario):
        accepted, _ = range_of(key)
        if not (value in accepted):
            raise ValueError(f"scenario {shown} = {value!r} is outside its accepted range "
                             f"{accepted}")


def _show(bound: float) -> str:
    return str(bound) if isinstance(bound, int) else f"{bound:g}"


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)
