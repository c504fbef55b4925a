"""SVGs of the diagrams from Drake's graphviz export (needs graphviz's `dot`)."""

import shutil
import subprocess
from pathlib import Path

from .io import atomic_write_bytes


def example_diagrams(scenario=None) -> dict:
    """The diagrams we publish, built from `scenario` (default: ``wipe_incline_demo``) with an
    untrained backbone and reflex (wiring does not depend on weights)."""
    from .diagram import MakeUniReflexDiagram, make_reflex_network
    from .networks import MlpChunkBackbone
    from .scenario import load_scenario
    from .station.bimanual_station import MakeBimanualStation

    scenario = scenario or load_scenario("wipe_incline_demo")
    station = MakeBimanualStation(scenario)
    backbone = MlpChunkBackbone(obs_dim=station.observation_size)
    reflex = make_reflex_network(scenario, backbone)
    return {"unireflex": MakeUniReflexDiagram(scenario, backbone, reflex), "station": station}


def render_svg(diagram, path, max_depth: int = 1) -> Path:
    """Writes `diagram` (expanded to `max_depth` levels) as SVG to `path`, atomically."""
    dot = shutil.which("dot")
    if dot is None:
        raise RuntimeError("graphviz's `dot` is not on PATH (install it: apt-get install graphviz)")
    svg = subprocess.run([dot, "-Tsvg"], input=diagram.GetGraphvizString(max_depth=max_depth).encode(),
                         capture_output=True, check=True).stdout
    return atomic_write_bytes(path, svg)


def render_all(out_dir) -> list[Path]:
    """Renders every published diagram to ``out_dir/<name>.svg``."""
    return [render_svg(d, Path(out_dir) / f"{name}.svg") for name, d in example_diagrams().items()]
