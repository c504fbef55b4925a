"""The evaluation suites (paper §5) as lists of episode specs (``evaluate.episode``).

- ``success`` (Table 1): every backbone × task, frozen and UniReflex on the same seeds, and
  the monolithic force-aware baselines (``BASELINES``, ``networks/force_aware.py``) as they
  run, under fixed impedance ("frozen": they have no reflex);
- ``ablations`` (Table 2): DP on the sustained-contact tasks, UniReflex under every
  ``controllers.ablation`` beside full UniReflex and the frozen policy;
- ``recovery`` (Table 3): frozen vs UniReflex under the tasks' dynamic disturbances (Wipe
  (Curve), Peel Note, Flip Chip Box) and a 1–2 cm pre-contact TCP bias (Wipe (Incline), Wipe
  (Curve), Plug Charger), T_rec against the task's target force;
- ``rates`` (Q4): DP on the disturbed Wipe (Curve) (``rate_task``), one reflex per rate (trained at that rate:
  ``benchmarks/rate_sweep.py`` makes them) at the nominal latency, and the latency swept at the
  nominal rate and without a reflex;
- ``force_tracking`` (the figure): traced UniReflex + DP on Wipe (Incline), and every backbone
  frozen vs UniReflex, and every baseline, on Peel Note (its effective force);
- ``generalisation`` (beyond the paper): Table 1 (baselines included) on layouts a little outside the ranges the
  demonstrations sampled (``GENERALISATION``: each range stated in the report); a layout the
  arms cannot reach is counted as such (``UnreachableLayoutError``), not as a failure.

Seeds are ``seed0 … seed0 + trials − 1`` for every cell (held out: ``evaluate.heldout``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .episode import ABLATION, DIAGRAMS

SUITES = ("success", "ablations", "recovery", "rates", "force_tracking", "generalisation")
BACKBONES = ("dp", "flow", "wam")  # the frozen backbones the reflex is added to
# monolithic force-aware policies, no reflex, fixed impedance: networks.registry.FORCE_AWARE
# (spelled out here so that building the CLI needs no torch; a test checks they agree)
BASELINES = ("forcevla", "tavla", "rdp")
# The chunk executor every episode runs (controllers.policy.action_clock, blend_time: the
# defaults of controllers_config.ChunkPolicyConfig, spelled out for the same reason; a test
# checks they agree). It is part of each spec, so records made under another executor are
# refused by a results folder, not mixed in.
EXECUTOR = {"action_clock": "sample", "blend_time": 0.3}
ALL_TASKS = ("plug_charger", "wipe_incline", "wipe_curve", "peel_note", "flip_chip_box")
SUSTAINED_TASKS = ("wipe_incline", "wipe_curve", "peel_note", "flip_chip_box")
# condition -> (its tasks, task -> its scenario override, what T_rec counts from)
RECOVERY_CONDITIONS = {
    "disturbance": (("wipe_curve", "peel_note", "flip_chip_box"),
                    lambda task: {task: {"disturbance": {"enabled": True}}}, "disturbance"),
    "tcp_bias": (("wipe_incline", "wipe_curve", "plug_charger"),
                 lambda task: {"tcp_bias": {"enabled": True}}, "contact"),
}
RATE_TASK, NOMINAL_RATE, NOMINAL_LATENCY = "wipe_curve", 100.0, 0.1
# Generalisation (beyond the paper): each task's layout drawn a little outside what its
# demonstrations sampled — task -> (override, the range evaluated, the range trained on).
GENERALISATION = {
    "wipe_incline": ({"wipe_incline": {"incline_deg": [25.0, 30.0]}},
                     "board incline 25–30°", "0–25°"),
    "wipe_curve": ({"wipe_curve": {"radius": [0.2, 0.25]}},
                   "board radius 0.20–0.25 m", "0.25–0.60 m"),
    "plug_charger": ({"plug_charger": {"socket_yaw_deg": 20.0, "socket_tilt_deg": 11.0}},
                     "socket yaw ±20°, tilt ±11°", "±15°, ±8°"),
    "peel_note": ({"peel_note": {"incline_deg": [15.0, 20.0]}},
                  "support incline 15–20°", "0–15°"),
    "flip_chip_box": ({"flip_chip_box": {"box_size": [0.13, 0.08, 0.045]}},
                      "box 13 × 8 × 4.5 cm", "12 × 8 × 4 cm"),
}


@dataclass
class SuitePlan:
    """What the suites run: `trials` seeds per cell from `seed0`, episodes of `duration` [s],
    the backbones and baselines `kinds` and `tasks` (each suite keeps those it has), the
    checkpoints in
    `checkpoints` ({kind}.safetensors, reflex_{kind}.safetensors; None: the shipped ones), and
    for ``rates`` a folder `rate_reflexes` of reflex_{rate}hz.safetensors. `diagrams` (None:
    all) keeps only the episodes of those diagrams (``frozen``, ``unireflex``,
    ``ablation:NAME``), e.g. one ablation row of Table 2 on validation seeds."""

    trials: int = 50
    seed0: int = 2000
    duration: float = 12.0
    kinds: tuple[str, ...] = BACKBONES + BASELINES
    tasks: tuple[str, ...] = ALL_TASKS
    ablation_trials: int | None = None  # default: trials
    rate_trials: int | None = None  # default: trials
    checkpoints: str | None = None
    rate_reflexes: str | None = None
    rate_task: str = RATE_TASK
    rates: tuple[float, ...] = (25.0, 50.0, 100.0, 200.0, 500.0)
    latencies: tuple[float, ...] = (0.05, 0.1, 0.3)
    traced_seeds: int = 1  # force_tracking: episodes per cell whose trace is kept
    executor: dict | None = None  # the chunk executor (EXECUTOR's keys); None: EXECUTOR
    diagrams: tuple[str, ...] | None = None  # None: every diagram of each suite

    def __post_init__(self):
        if self.trials < 1 or (self.ablation_trials or 1) < 1 or (self.rate_trials or 1) < 1:
            raise ValueError(f"trials must be >= 1, got {self.trials}, {self.ablation_trials}, "
                             f"{self.rate_trials}")
        if not self.duration > 0:
            raise ValueError(f"duration must be > 0 s, got {self.duration}")
        for name, values, known in (("kinds", self.kinds, BACKBONES + BASELINES),
                                    ("tasks", self.tasks, ALL_TASKS)):
            unknown = sorted(set(values) - set(known))
            if unknown or not values:
                raise ValueError(f"{name} must be a non-empty subset of {known}, got {list(values)}")
        if self.diagrams is not None:
            known = every_diagram()
            unknown = sorted(set(self.diagrams) - set(known))
            if unknown or not self.diagrams:
                raise ValueError(f"diagrams must be a non-empty subset of {known}, got "
                                 f"{list(self.diagrams)}")
        self.executor = {**EXECUTOR, **(self.executor or {})}
        if set(self.executor) != set(EXECUTOR):
            raise ValueError(f"executor must give exactly {sorted(EXECUTOR)}, got {self.executor}")

    def backbone(self, kind: str) -> str:
        from ..checkpoints import checkpoint_path
        return str(checkpoint_path(kind) if self.checkpoints is None
                   else Path(self.checkpoints) / f"{kind}.safetensors")

    def reflex(self, kind: str) -> str:
        from ..checkpoints import reflex_checkpoint_path
        return str(reflex_checkpoint_path(kind) if self.checkpoints is None
                   else Path(self.checkpoints) / f"reflex_{kind}.safetensors")

    def rate_reflex(self, rate: float) -> str:
        if self.rate_reflexes is None:
            raise ValueError("the rates suite needs --rate-reflexes DIR (reflex_{rate}hz.safetensors "
                             "per rate: python benchmarks/rate_sweep.py --out DIR makes them)")
        return str(Path(self.rate_reflexes) / f"reflex_{rate:g}hz.safetensors")


def as_override(mapping: dict) -> str:
    """A scenario override mapping as the one-line YAML an episode spec carries."""
    import yaml

    return yaml.safe_dump(mapping, default_flow_style=True, sort_keys=False, width=10**6).strip()


def episode_spec(plan: SuitePlan, kind: str, task: str, seed: int, diagram: str, **extra) -> dict:
    return {"kind": kind, "backbone": plan.backbone(kind), "reflex": plan.reflex(kind),
            "task": task, "seed": seed, "duration": plan.duration, "diagram": diagram,
            "condition": "nominal", "override": "", "executor": dict(plan.executor), **extra}


def every_diagram() -> tuple[str, ...]:
    """Frozen, UniReflex and UniReflex under each ``controllers.ablation`` (Table 2's rows)."""
    from ..controllers_config import ABLATIONS

    return (*DIAGRAMS, *(f"{ABLATION}{a}" for a in sorted(ABLATIONS) if a != "none"))


def diagrams_of(kind: str) -> tuple[str, ...]:
    """The diagrams a kind runs in Table 1: frozen and UniReflex, or a baseline as it is."""
    return DIAGRAMS if kind in BACKBONES else ("frozen",)


def networks(spec: dict) -> tuple[str, ...]:
    """The checkpoints an episode runs: its backbone, and its reflex unless frozen."""
    return (spec["backbone"],) + ((spec["reflex"],) if spec["diagram"] != "frozen" else ())


def suite_specs(suite: str, plan: SuitePlan) -> list[dict]:
    """The episode specs of `suite` (module docstring)."""
    seeds = range(plan.seed0, plan.seed0 + plan.trials)
    reflexed = [k for k in plan.kinds if k in BACKBONES]  # the suites of frozen X vs UniReflex + X
    if suite == "success":
        return [episode_spec(plan, k, t, s, d) for k in plan.kinds for t in plan.tasks for s in seeds
                for d in diagrams_of(k)]
    if suite == "ablations":
        seeds = range(plan.seed0, plan.seed0 + (plan.ablation_trials or plan.trials))
        return [episode_spec(plan, "dp", t, s, d) for t in plan.tasks if t in SUSTAINED_TASKS
                for s in seeds for d in every_diagram()]
    if suite == "recovery":
        return [episode_spec(plan, k, t, s, d, condition=name, override=as_override(override(t)),
                             recovery=recovery)
                for name, (tasks, override, recovery) in RECOVERY_CONDITIONS.items()
                for k in reflexed for t in tasks if t in plan.tasks for s in seeds for d in DIAGRAMS]
    if suite == "rates":
        return _rate_specs(plan)
    if suite == "generalisation":
        return [episode_spec(plan, k, t, s, d, condition="generalisation",
                             override=as_override(GENERALISATION[t][0]))
                for k in plan.kinds for t in plan.tasks for s in seeds for d in diagrams_of(k)]
    if suite == "force_tracking":
        out = [episode_spec(plan, k, "peel_note", s, d, trace=i < plan.traced_seeds)
               for k in plan.kinds for i, s in enumerate(seeds) for d in diagrams_of(k)]
        if "dp" in plan.kinds:
            out.append(episode_spec(plan, "dp", "wipe_incline", plan.seed0, "unireflex", trace=True))
        return out
    raise ValueError(f"unknown suite {suite!r}; the suites are {SUITES} and 'all'")


def _rate_specs(plan: SuitePlan) -> list[dict]:
    if NOMINAL_RATE not in plan.rates:
        raise ValueError(f"rates must include the nominal {NOMINAL_RATE:g} Hz, got {plan.rates}")
    points = {(r, NOMINAL_LATENCY) for r in plan.rates}
    points |= {(r, L) for L in plan.latencies for r in (NOMINAL_RATE, None)}
    tasks, override, _ = RECOVERY_CONDITIONS["disturbance"]
    if plan.rate_task not in tasks:
        raise ValueError(f"the rate sweep needs a task with a disturbance {tasks}, got {plan.rate_task!r}")
    specs = []
    for rate, latency in sorted(points, key=lambda p: (p[0] or 0.0, p[1])):
        controllers = {"policy": {"latency": latency}}
        if rate is not None:
            controllers["reflex"] = {"period": 1.0 / rate}
        name = f"rate_{'none' if rate is None else f'{rate:g}hz'}_L{latency:g}"
        for s in range(plan.seed0, plan.seed0 + (plan.rate_trials or plan.trials)):
            specs.append({**episode_spec(plan, "dp", plan.rate_task, s, "frozen" if rate is None else "unireflex",
                                         condition=name, recovery="disturbance", rate=rate,
                                         latency=latency, allow_contract=["latency"],
                                         override=as_override({**override(plan.rate_task),
                                                               "controllers": controllers})),
                          **({"reflex": plan.rate_reflex(rate)} if rate is not None else {})})
    return specs


def plan_specs(suites, plan: SuitePlan) -> list[dict]:
    """The specs of `suites` ("all": every suite), one per episode key: a key two suites share
    (a Peel Note episode of ``success`` and ``force_tracking``) runs once, traced if either
    wants its trace; only `plan.diagrams`' episodes where it names some."""
    from .episode import spec_key

    names = SUITES if "all" in suites else tuple(suites)
    merged: dict[tuple, dict] = {}
    for suite in names:
        for spec in suite_specs(suite, plan):
            if plan.diagrams is not None and spec["diagram"] not in plan.diagrams:
                continue
            key = spec_key(spec)
            if key in merged:
                merged[key]["trace"] = bool(merged[key].get("trace") or spec.get("trace"))
            else:
                merged[key] = spec
    if not merged and plan.diagrams is not None:
        raise ValueError(f"no episode of the suites {list(names)} runs one of the diagrams "
                         f"{list(plan.diagrams)} on the tasks {list(plan.tasks)}")
    return list(merged.values())
