"""The diagram gallery (``diagrams/*.svg``): SVGs of every diagram variant, from Drake's Graphviz
export, each stamped with the sha256 of its normalised DOT source so that a test can tell a stale
SVG without graphviz installed.

Drake's ``GetGraphvizString`` names every node and cluster by the system's id (``_284``,
``s136``, ``cluster284diagram``, ``clusters284out`` …), which depends on how many systems the
process built before; and it writes a diagram's connections in the order of a map keyed by
system pointers, which can differ between machines. ``normalized_dot`` renames the ids in
order of first appearance (nodes are written in the diagram's deterministic subsystem order,
before any connection) and sorts each run of connection lines; what is left is the wiring: the
systems, their class names and names, their ports and the connections.

Rendering needs graphviz's ``dot`` (``apt-get install graphviz``); hashing and checking do not.
"""

from __future__ import annotations

import hashlib
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .controllers_config import ABLATIONS
from .io import atomic_write_bytes

REGENERATE = "python diagrams/render.py"
HASH_KEY = "unireflex-dot-sha256"
_HASH_COMMENT = re.compile(rf"<!--\s*{HASH_KEY}:\s*([0-9a-f]{{64}})\b")

# Where Drake's DOT carries a system id: the graph, a diagram's clusters, its port nodes, a
# subsystem's node. A number is only rewritten where one of these declares it an id.
_ID_DECLARATIONS = (re.compile(r"^digraph _(\d+) \{", re.M),
                    re.compile(r"^subgraph cluster(\d+)diagram \{", re.M),
                    re.compile(r"^s(\d+) \[", re.M))
_ID_TOKEN = re.compile(r"\b(_|s|cluster|clusters)(\d+)(diagram|subsystems|in|out)?\b")


def normalized_dot(diagram, max_depth: int = 1) -> str:
    """``diagram.GetGraphvizString(max_depth)`` with the per-process system ids renamed
    ``_0``, ``s1`` … in order of first appearance and each run of connection lines sorted."""
    dot = diagram.GetGraphvizString(max_depth=max_depth).replace("\r\n", "\n")
    declared = {m for pattern in _ID_DECLARATIONS for m in pattern.findall(dot)}
    order: dict[str, int] = {}

    def rename(match: re.Match) -> str:
        prefix, number, suffix = match.groups()
        if number not in declared:
            return match.group(0)
        return f"{prefix}{order.setdefault(number, len(order))}{suffix or ''}"

    lines = [_ID_TOKEN.sub(rename, line).rstrip() for line in dot.split("\n")]
    out, edges = [], []
    for line in lines + [""]:  # the sentinel flushes a trailing run of edges
        if " -> " in line:
            edges.append(line)
            continue
        out += sorted(edges)
        edges = []
        out.append(line)
    return "\n".join(out[:-1]).strip() + "\n"


def dot_sha256(diagram, max_depth: int = 1) -> str:
    """The sha256 (hex) of ``normalized_dot(diagram, max_depth)``."""
    return hashlib.sha256(normalized_dot(diagram, max_depth).encode()).hexdigest()


@dataclass(frozen=True)
class DiagramVariant:
    """One diagram of the gallery: ``diagrams/<name>.svg``."""
    name: str
    description: str  # one line, for the README and the SVG's comment
    build: Callable  # (scenario) -> Diagram


def _backbone_for(scenario, multitask: bool = False):
    """An untrained backbone that fits the scenario's station (wiring does not depend on
    weights or widths): a small single-task MLP, or a task-conditioned DP U-Net that takes the
    padded observation, as the shipped checkpoints do."""
    import torch

    from .networks import MlpChunkBackbone
    from .networks.registry import make_backbone
    from .station.bimanual_station import MakeBimanualStation

    torch.manual_seed(0)
    if multitask:
        return make_backbone("dp")
    return MlpChunkBackbone(obs_dim=MakeBimanualStation(scenario).observation_size,
                            latent_dim=16, widths=(32,))


def _unireflex(scenario, multitask: bool = False):
    from .diagram import MakeUniReflexDiagram, make_reflex_network

    backbone = _backbone_for(scenario, multitask)
    return MakeUniReflexDiagram(scenario, backbone, make_reflex_network(scenario, backbone))


def _frozen(scenario):
    from .diagram import MakeUniReflexDiagram

    return MakeUniReflexDiagram(scenario, _backbone_for(scenario), None)


def _baseline(kind: str) -> Callable:
    """The builder of a monolithic force-aware baseline of `kind` under fixed impedance: a
    TA-VLA-style one's observation ends with the joint-torque history the diagram makes of each
    arm's state and wrench; an RDP-style one's with the wrench now, its ReactiveChunkPolicy
    decoding each waypoint with it."""
    def build(scenario):
        import torch

        from .diagram import MakeUniReflexDiagram
        from .networks.registry import make_backbone

        torch.manual_seed(0)
        return MakeUniReflexDiagram(scenario, make_backbone(kind), None)
    return build


def _tcp_bias(scenario):
    from dataclasses import replace  # the same scenario with the bias switched on

    return _unireflex(replace(scenario, tcp_bias=replace(scenario.tcp_bias, enabled=True)).validate())


def _ablation(name: str) -> Callable:
    """The builder of UniReflex under ``controllers.ablation = name``."""
    def build(scenario):
        from dataclasses import replace

        return _unireflex(replace(scenario, controllers=replace(scenario.controllers,
                                                                ablation=name)).validate())
    return build


def _station(scenario):
    from .station.bimanual_station import MakeBimanualStation

    return MakeBimanualStation(scenario)


VARIANTS = (
    DiagramVariant("unireflex", "UniReflex: ChunkPolicy → GruReflex, ContactGate and VIC per arm, "
                   "closed around the station", _unireflex),
    DiagramVariant("frozen_policy", "the frozen backbone alone under fixed impedance "
                   "(reflex=None: no GRU, no gates; constant gate 0 and zero reflex inputs)",
                   _frozen),
    DiagramVariant("unireflex_tcp_bias", "UniReflex with the TCP bias on (tcp_bias.enabled): "
                   "a TcpBias block between the policy's pose target and that arm's VIC",
                   _tcp_bias),
    DiagramVariant("unireflex_multitask", "UniReflex with a task-conditioned backbone (the "
                   "shipped checkpoints): the observation zero-padded to 8 keypoints",
                   lambda scenario: _unireflex(scenario, multitask=True)),
    DiagramVariant("baseline_tavla", "a monolithic force-aware baseline (TA-VLA-style) under "
                   "fixed impedance: ExternalJointTorque per arm → ForceHistory → the end of its "
                   "observation", _baseline("tavla")),
    DiagramVariant("baseline_rdp", "the RDP-style baseline under fixed impedance: the wrenches "
                   "now at the end of its observation, a ReactiveChunkPolicy decoding each "
                   "waypoint of the slow latent chunk with them", _baseline("rdp")),
    DiagramVariant("station", "MakeBimanualStation alone: plant, arm sensors, task objects, "
                   "keypoint noise, every port exported", _station),
    *(DiagramVariant(f"ablation_{name}", f"ablation {name!r} (paper Table 2): {text}",
                     _ablation(name)) for name, text in ABLATIONS.items() if name != "none"),
)


def example_diagrams(scenario=None) -> dict:
    """{name: diagram} of every gallery variant, built from `scenario` (default:
    ``wipe_incline_demo``) with untrained networks (wiring does not depend on weights)."""
    from .scenario import load_scenario

    scenario = scenario or load_scenario("wipe_incline_demo")
    return {v.name: v.build(scenario) for v in VARIANTS}


def svg_of(diagram, max_depth: int = 1, comment: str = "") -> bytes:
    """The SVG of `diagram` (expanded to `max_depth` levels), laid out by ``dot`` from its
    normalised DOT, with the ``HASH_KEY`` comment (that DOT's sha256) after the XML prologue."""
    dot = shutil.which("dot")
    if dot is None:
        raise RuntimeError("graphviz's `dot` is not on PATH (install it: apt-get install graphviz)")
    source = normalized_dot(diagram, max_depth)  # laid out from it: no per-process ids in the SVG
    svg = subprocess.run([dot, "-Tsvg"], input=source.encode(), capture_output=True,
                         check=True).stdout.decode()
    digest = hashlib.sha256(source.encode()).hexdigest()
    stamp = (f"<!-- {HASH_KEY}: {digest} (normalised Graphviz DOT, "
             f"max_depth={max_depth}{'; ' + comment if comment else ''}; regenerate: {REGENERATE}) -->\n")
    at = svg.find("<svg")
    if at < 0:
        raise RuntimeError(f"dot wrote no <svg> element: {svg[:200]!r}")
    return (svg[:at] + stamp + svg[at:]).encode()


def render_svg(diagram, path, max_depth: int = 1, comment: str = "") -> Path:
    """Writes `diagram` as SVG (with its DOT hash, see ``svg_of``) to `path`, atomically."""
    return atomic_write_bytes(path, svg_of(diagram, max_depth, comment))


def render_all(out_dir) -> list[Path]:
    """Renders every variant to ``out_dir/<name>.svg``."""
    from .scenario import load_scenario

    scenario = load_scenario("wipe_incline_demo")
    return [render_svg(v.build(scenario), Path(out_dir) / f"{v.name}.svg", comment=v.description)
            for v in VARIANTS]


def committed_sha256(svg_path) -> str | None:
    """The DOT hash stamped in an SVG of the gallery (None: no stamp)."""
    match = _HASH_COMMENT.search(Path(svg_path).read_text(errors="replace"))
    return match.group(1) if match else None


def stale_diagrams(directory, diagrams: dict | None = None) -> list[str]:
    """What is wrong with the gallery in `directory` (the repository's ``diagrams/``) against the current code (`diagrams`:
    ``example_diagrams()`` by default): one line per missing, unstamped, stale or unknown SVG;
    empty when every SVG matches."""
    directory = Path(directory)
    diagrams = example_diagrams() if diagrams is None else diagrams
    problems = []
    for name, diagram in diagrams.items():
        path = directory / f"{name}.svg"
        if not path.exists():
            problems.append(f"{path} is missing")
            continue
        stamped, current = committed_sha256(path), dot_sha256(diagram)
        if stamped is None:
            problems.append(f"{path} has no {HASH_KEY} stamp")
        elif stamped != current:
            problems.append(f"{path} is stale: it shows DOT {stamped[:12]}…, the code builds "
                            f"{current[:12]}…")
    problems += [f"{path} is not a diagram the code builds (delete it)"
                 for path in sorted(directory.glob("*.svg")) if path.stem not in diagrams]
    return problems
