"""The diagram gallery (diagrams/*.svg) matches the code: each SVG carries the sha256 of its
diagram's normalised Graphviz DOT, compared here with the DOT the code builds now (no `dot`
needed), and that hash changes with the wiring but not with the per-process system ids."""

import random
import shutil
from pathlib import Path

import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource, Gain

from unireflex_drake.graphviz import (HASH_KEY, REGENERATE, VARIANTS, committed_sha256, dot_sha256,
                                      example_diagrams, normalized_dot, render_svg, stale_diagrams)

ROOT = Path(__file__).parents[1]
GALLERY_DIR = ROOT / "diagrams"


@pytest.fixture(scope="module")
def diagrams():
    return example_diagrams()


def test_every_committed_svg_matches_the_code(diagrams):
    assert set(diagrams) == {v.name for v in VARIANTS}
    problems = stale_diagrams(GALLERY_DIR, diagrams)
    assert not problems, "\n".join(problems) + f"\nrun {REGENERATE}"


def test_the_readme_shows_every_variant():
    readme = (ROOT / "README.md").read_text()
    missing = [v.name for v in VARIANTS if f"(diagrams/{v.name}.svg)" not in readme]
    assert not missing, f"README.md's diagram gallery lacks {missing}"


def test_the_variants_are_wired_differently(diagrams):
    hashes = {name: dot_sha256(d) for name, d in diagrams.items()}
    assert len(set(hashes.values())) == len(hashes), hashes
    frozen = normalized_dot(diagrams["frozen_policy"])
    assert "name=gru_reflex" not in frozen and "name=no_reflex_gate" in frozen
    assert "name=tcp_bias" in normalized_dot(diagrams["unireflex_tcp_bias"])
    assert "name=padded_observation" in normalized_dot(diagrams["unireflex_multitask"])


def adder_diagram(swap=False, gain_name="gain"):
    """a, b → adder (a to input 0, b to input 1, or swapped) → gain."""
    builder = DiagramBuilder()
    a = builder.AddNamedSystem("a", ConstantVectorSource([1.0]))
    b = builder.AddNamedSystem("b", ConstantVectorSource([2.0]))
    adder = builder.AddNamedSystem("adder", Adder(2, 1))
    gain = builder.AddNamedSystem(gain_name, Gain(3.0, 1))
    first, second = (b, a) if swap else (a, b)
    builder.Connect(first.get_output_port(), adder.get_input_port(0))
    builder.Connect(second.get_output_port(), adder.get_input_port(1))
    builder.Connect(adder.get_output_port(), gain.get_input_port())
    builder.ExportOutput(gain.get_output_port(), "y")
    return builder.Build()


def test_the_hash_ignores_system_ids_and_follows_the_wiring():
    one, again = adder_diagram(), adder_diagram()
    raw = one.GetGraphvizString(max_depth=1), again.GetGraphvizString(max_depth=1)
    assert raw[0] != raw[1]  # Drake names nodes by system id: a second build differs ...
    assert normalized_dot(one) == normalized_dot(again)  # ... the normalised source does not
    assert dot_sha256(one) == dot_sha256(again)
    assert dot_sha256(adder_diagram(swap=True)) != dot_sha256(one)  # a changed port wiring
    assert dot_sha256(adder_diagram(gain_name="scale")) != dot_sha256(one)  # a renamed block


class ShuffledEdges:
    """A diagram's DOT with its connection lines in another order (as a different memory layout
    gives: Drake writes them in the order of a map keyed by system pointers)."""

    def __init__(self, diagram, seed):
        self._dot, self._seed = diagram.GetGraphvizString(max_depth=1), seed

    def GetGraphvizString(self, max_depth):
        lines = self._dot.split("\n")
        at = [i for i, line in enumerate(lines) if " -> " in line]
        edges = [lines[i] for i in at]
        random.Random(self._seed).shuffle(edges)
        for i, line in zip(at, edges):
            lines[i] = line
        return "\n".join(lines)


def test_the_hash_ignores_the_order_of_connections(diagrams):
    diagram = diagrams["unireflex"]
    shuffled = [ShuffledEdges(diagram, seed) for seed in range(3)]
    assert len({s.GetGraphvizString(1) for s in shuffled}) == 3
    assert {dot_sha256(s) for s in shuffled} == {dot_sha256(diagram)}


def test_a_stale_missing_or_unknown_svg_is_reported(diagrams, tmp_path):
    for path in GALLERY_DIR.glob("*.svg"):
        shutil.copy(path, tmp_path / path.name)
    stale = tmp_path / "unireflex.svg"
    stamped = committed_sha256(stale)
    stale.write_text(stale.read_text().replace(stamped, dot_sha256(adder_diagram())))
    (tmp_path / "station.svg").unlink()
    (tmp_path / "old_variant.svg").write_text("<svg/>")
    unstamped = tmp_path / "frozen_policy.svg"
    unstamped.write_text(unstamped.read_text().replace(HASH_KEY, "something-else"))
    problems = stale_diagrams(tmp_path, diagrams)
    assert len(problems) == 4, problems
    text = "\n".join(problems)
    for expected in ("unireflex.svg is stale", "station.svg is missing",
                     "frozen_policy.svg has no", "old_variant.svg is not a diagram"):
        assert expected in text


@pytest.mark.skipif(shutil.which("dot") is None, reason="graphviz's dot is not installed")
def test_a_rendered_svg_carries_its_hash(diagrams, tmp_path):
    for name in ("frozen_policy", "unireflex_tcp_bias"):
        path = render_svg(diagrams[name], tmp_path / f"{name}.svg")
        text = path.read_text()
        assert text.lstrip().startswith("<?xml") and "</svg>" in text
        assert committed_sha256(path) == dot_sha256(diagrams[name])
        assert "--" not in text.split(f"<!-- {HASH_KEY}", 1)[1].split("-->", 1)[0]  # valid XML
    # two renders of a variant are byte-identical (no per-process ids left in the SVG)
    again = render_svg(example_diagrams()["frozen_policy"], tmp_path / "again.svg")
    assert again.read_bytes() == (tmp_path / "frozen_policy.svg").read_bytes()

