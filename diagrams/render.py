"""Regenerates the diagram gallery, an SVG of every diagram variant stamped with the hash of its
normalised DOT (unireflex_drake/graphviz.py): python diagrams/render.py [OUT_DIR]."""

import sys
from pathlib import Path

from unireflex_drake.graphviz import render_all

if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent
    for path in render_all(out):
        print(f"wrote {path}")
