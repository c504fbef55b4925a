"""Every notebook in notebooks/ executes headless in quick mode (UNIREFLEX_QUICK=1), on a kernel
that is this interpreter (the venv's python), in a temporary copy; and every committed notebook
is stripped of outputs."""

import json
import shutil
import sys
from pathlib import Path

import nbformat
import pytest
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import KernelManager
from nbclient import NotebookClient

NOTEBOOK_DIR = Path(__file__).parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
KERNEL = "unireflex-test-python"
CELL_TIMEOUT_S = 300


@pytest.fixture(scope="module")
def kernel_manager_factory(tmp_path_factory):
    """Kernel managers for a kernelspec written here: ``sys.executable -m ipykernel_launcher``
    with UNIREFLEX_QUICK=1, found only through this spec manager (a user's own ``python3``
    kernelspec, which may point at another interpreter, is never consulted)."""
    kernels = tmp_path_factory.mktemp("kernels")
    (kernels / KERNEL).mkdir()
    (kernels / KERNEL / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "unireflex tests", "language": "python",
        "env": {"UNIREFLEX_QUICK": "1"}}))
    specs = KernelSpecManager(kernel_dirs=[str(kernels)])
    return lambda: KernelManager(kernel_name=KERNEL, kernel_spec_manager=specs)


def test_the_notebooks_are_found():
    assert {"01_build_and_simulate", "04_multirate_timing"} <= {p.stem for p in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes_in_quick_mode(path, kernel_manager_factory, tmp_path):
    copy = tmp_path / path.name
    shutil.copy(path, copy)
    nb = nbformat.read(copy, as_version=4)
    # a last cell reports the kernel's interpreter and the flag it saw
    nb.cells.append(nbformat.v4.new_code_cell(
        "import os, sys; print(sys.executable); print(os.environ.get('UNIREFLEX_QUICK'))"))
    client = NotebookClient(nb, km=kernel_manager_factory(), kernel_name=KERNEL,
                            timeout=CELL_TIMEOUT_S, resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError (with the traceback) on the first failing cell
    nbformat.write(nb, copy)  # the executed copy, for a look after a failure
    errors = [o for cell in nb.cells for o in cell.get("outputs", []) if o.output_type == "error"]
    assert not errors, errors
    unrendered = [i for i, cell in enumerate(nb.cells) for o in cell.get("outputs", [])
                  if o.get("data", {}).get("text/plain", "").startswith("<Figure size")
                  and not {"image/png", "image/svg+xml"} & set(o["data"])]
    assert not unrendered, f"cells {unrendered} show a figure's repr, not the figure (show_figure)"
    executable, quick = "".join(o.get("text", "") for o in nb.cells[-1].outputs).split()
    assert Path(executable).resolve() == Path(sys.executable).resolve()
    assert quick == "1"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_notebook_has_no_outputs_and_reads_the_quick_flag(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    assert code, f"{path.name} has no code cell"
    dirty = [i for i, cell in enumerate(nb.cells) if cell.cell_type == "code"
             and (cell.outputs or cell.execution_count is not None)]
    assert not dirty, f"{path.name}: cells {dirty} have outputs or execution counts (strip them)"
    assert "quick_mode()" in code[0].source or "UNIREFLEX_QUICK" in code[0].source, (
        f"{path.name}: the first code cell must read the quick flag (notebook_helpers.quick_mode())")
