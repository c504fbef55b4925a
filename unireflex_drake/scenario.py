"""Scenarios: everything one simulated episode depends on, loaded from YAML into dataclasses.

As in Drake's ``examples/hardware_sim``: a ``Scenario`` dataclass (a comment on each field),
named scenarios in ``scenarios/*.yaml`` loaded with ``pydrake.common.yaml.yaml_load_typed``,
an optional YAML text override (e.g. ``--override "{seed: 3}"``), and the random seed inside
the scenario. Unknown keys are errors; every value is checked before any simulation starts.
"""


import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import typing

import yaml
from pydrake.common.yaml import yaml_load, yaml_load_typed

from .controllers_config import ControllersConfig
from .scenario_limits import check_finite, check_ranges
from .station.bimanual_station import StationConfig
from .tasks import (TASKS, FlipChipBoxConfig, PeelNoteConfig, PlugChargerConfig, TaskLayout, WipeCurveConfig,
                    WipeInclineConfig)
from .tasks import make_task_layout as _make_task_layout
from .systems.faults import FaultConfig
from .systems.tcp_bias import TcpBiasConfig
from .teleop.config import TeleopConfig

SCENARIO_DIR = Path(__file__).parent / "scenarios"


@dataclass
class Scenario:
    """One episode's full configuration."""

    # Seed of every random draw of the episode (layout, sensor noise, policy sampling).
    seed: int = 0
    # Task name: one of TASKS.
    task: str = "wipe_incline"
    # Simulated duration of a policy rollout [s] (a demonstration lasts as its script).
    duration: float = 10.0
    # The cell: plant step, contact model, arm placement, sensor noise.
    station: StationConfig = field(default_factory=StationConfig)
    # Task parameters and randomisation ranges.
    wipe_incline: WipeInclineConfig = field(default_factory=WipeInclineConfig)
    plug_charger: PlugChargerConfig = field(default_factory=PlugChargerConfig)
    wipe_curve: WipeCurveConfig = field(default_factory=WipeCurveConfig)
    peel_note: PeelNoteConfig = field(default_factory=PeelNoteConfig)
    flip_chip_box: FlipChipBoxConfig = field(default_factory=FlipChipBoxConfig)
    # The simulated bilateral teleoperation that produces demonstrations and labels.
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    # Rates, gains and limits of ChunkPolicy, GruReflex, ContactGate and the VIC.
    controllers: ControllersConfig = field(default_factory=ControllersConfig)
    # Table 3's pre-contact TCP bias on a policy rollout's pose target (any task; off by
    # default). The disturbances are per task: `<task>.disturbance`.
    tcp_bias: TcpBiasConfig = field(default_factory=TcpBiasConfig)
    # Injected faults (sensor, slow policy, reflex, simulator; all off by default) and the
    # rollout's blow-up detection: systems/faults.py.
    faults: FaultConfig = field(default_factory=FaultConfig)

    def validate(self):
        """Re-checks every field (YAML loading sets fields after construction): NaN and inf
        first, then each section's own checks, then every number's range (scenario_limits)."""
        check_finite(self)
        if self.task not in TASKS:
            raise ValueError(f"scenario.task must be one of {sorted(TASKS)}, got {self.task!r}")
        if not self.duration > 0:
            raise ValueError(f"scenario.duration must be > 0 s, got {self.duration}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"scenario.seed must be a non-negative integer, got {self.seed!r}")
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if dataclasses.is_dataclass(value):
                value.__post_init__()
        self.controllers.check_against(self.station)
        check_ranges(self)
        return self


def load_scenario(name: str = "wipe_incline_demo", filename: str | Path | None = None,
                  override: str | None = None) -> Scenario:
    """Loads scenario `name` from `filename` (default: the package's ``scenarios/`` file that
    defines it), applies the YAML text `override` on top, and validates the result."""
    if filename is None:
        candidates = [p for p in sorted(SCENARIO_DIR.glob("*.yaml"))
                      if name in (yaml_load(filename=str(p)) or {})]
        if not candidates:
            known = sorted(k for p in SCENARIO_DIR.glob("*.yaml")
                           for k in yaml_load(filename=str(p)) or {})
            raise KeyError(f"no scenario named {name!r}; the package defines {known}")
        filename = candidates[0]
    where = f"scenario {name!r} ({filename}{', override ' + repr(override) if override else ''})"
    try:
        scenario = yaml_load_typed(schema=Scenario, filename=str(filename), child_name=name,
                                   defaults=Scenario())
        if override:
            scenario = yaml_load_typed(schema=Scenario, data=override, defaults=scenario)
    except RuntimeError as error:  # pydrake's message names the key and the expected type
        raise ValueError(f"{where}: {error}") from None
    except yaml.YAMLError as error:
        raise ValueError(f"{where}: not valid YAML: {' '.join(str(error).split())}") from None
    except (ValueError, TypeError) as error:  # a value of the wrong type: find its key
        data = yaml.safe_load(override) if override else {}
        bad = _mistyped(Scenario, data) or _mistyped(
            Scenario, (yaml.safe_load(Path(filename).read_text()) or {}).get(name))
        raise ValueError(f"{where}: {bad or error}") from None
    return scenario.validate()


_SCALARS = {int: (int,), float: (int, float), str: (str,), bool: (bool,)}


def _mistyped(schema, data, prefix: str = "") -> str | None:
    """'key = value; expected T' for the first value in `data` that does not fit `schema`."""
    if not isinstance(data, dict) or not dataclasses.is_dataclass(schema):
        return None
    hints = typing.get_type_hints(schema)
    for key, value in data.items():
        hint = hints.get(key)
        if hint is None:
            continue
        if dataclasses.is_dataclass(hint):
            found = _mistyped(hint, value, f"{prefix}{key}.")
            if found:
                return found
            continue
        base = typing.get_origin(hint) or hint
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if base is typing.Union and args:  # Optional[T]
            base = args[0]
        ok = _SCALARS.get(base)
        if ok is not None and value is not None and (
                not isinstance(value, ok) or (base is not bool and isinstance(value, bool))):
            return f"{prefix}{key} = {value!r}; expected {base.__name__}"
        if base is list and not isinstance(value, list):
            return f"{prefix}{key} = {value!r}; expected a list"
    return None


def make_task_layout(scenario: Scenario) -> TaskLayout:
    """The task layout drawn from the scenario's seed (the same seed gives the same layout)."""
    return _make_task_layout(scenario.task, getattr(scenario, scenario.task), scenario.seed)
