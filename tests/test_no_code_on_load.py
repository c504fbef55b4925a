"""No file format the project reads can run code on load: no pickle (or dill, joblib, shelve,
marshal), torch.load only with weights_only=True, numpy without allow_pickle, YAML only through
safe loaders, zarr only in format 3 (no object codecs), no eval/exec. Checked on the syntax
tree of every module of the package, the benchmarks and the notebooks, so a new use fails."""

import ast
import io
import json
from pathlib import Path

import pytest
import torch

from unireflex_drake.scenario import load_scenario
from unireflex_drake.training import stage1

ROOT = Path(__file__).resolve().parents[1]
UNSAFE_MODULES = {"pickle", "cPickle", "_pickle", "dill", "cloudpickle", "joblib", "shelve",
                  "marshal"}
UNSAFE_YAML = {"load", "load_all", "full_load", "full_load_all", "unsafe_load", "unsafe_load_all"}


def _kwarg(call: ast.Call, name: str):
    return next((k.value for k in call.keywords if k.arg == name), None)


def _is_const(node, value) -> bool:
    return isinstance(node, ast.Constant) and type(node.value) is type(value) and node.value == value


def violations(source: str, where: str = "<snippet>") -> list[str]:
    """Each use in `source` of a loader that can run code, as 'where:line: what'."""
    found = []
    for node in ast.walk(ast.parse(source)):
        line = f"{where}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            for name in names:
                if name.split(".")[0] in UNSAFE_MODULES:
                    found.append(f"{line}: imports {name}")
        if not isinstance(node, ast.Call):
            continue
        func = node.func
        attr = func.attr if isinstance(func, ast.Attribute) else None
        owner = func.value.id if attr and isinstance(func.value, ast.Name) else None
        if isinstance(func, ast.Name) and func.id in ("eval", "exec", "__import__"):
            found.append(f"{line}: calls {func.id}()")
        if owner == "torch" and attr == "load" and not _is_const(_kwarg(node, "weights_only"), True):
            found.append(f"{line}: torch.load without weights_only=True")
        allow_pickle = _kwarg(node, "allow_pickle")
        if owner in ("np", "numpy") and allow_pickle is not None and not _is_const(allow_pickle, False):
            found.append(f"{line}: {owner}.{attr} with allow_pickle")
        if owner == "yaml" and attr in UNSAFE_YAML:
            loader = _kwarg(node, "Loader")
            if not (attr in ("load", "load_all") and isinstance(loader, ast.Attribute)
                    and loader.attr in ("SafeLoader", "CSafeLoader")):
                found.append(f"{line}: yaml.{attr} without a safe loader")
        if owner == "zarr" and attr.startswith("open") and not _is_const(_kwarg(node, "zarr_format"), 3):
            found.append(f"{line}: zarr.{attr} without zarr_format=3")
        if attr == "read_pickle":
            found.append(f"{line}: calls {attr}()")
    return found


def _sources():
    for folder in ("unireflex_drake", "benchmarks"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            yield str(path.relative_to(ROOT)), path.read_text()
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(path.read_text())["cells"]
        code = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
        yield str(path.relative_to(ROOT)), "\n".join(
            line for line in code.splitlines() if not line.lstrip().startswith(("%", "!")))


def test_no_module_uses_a_format_that_runs_code_on_load():
    sources = list(_sources())
    assert len(sources) > 50  # the package, the benchmarks and the notebooks were found
    found = [v for where, text in sources for v in violations(text, where)]
    assert found == []


@pytest.mark.parametrize("snippet", [
    "import pickle", "from pickle import loads", "import dill", "import joblib", "import shelve",
    "import marshal",
    "torch.load(path)", "torch.load(path, weights_only=False)", "torch.load(path, map_location='cpu')",
    "np.load(path, allow_pickle=True)", "numpy.load(path, allow_pickle=flag)",
    "yaml.load(text)", "yaml.load(text, Loader=yaml.Loader)", "yaml.unsafe_load(text)",
    "yaml.full_load(text)",
    "zarr.open_group(path)", "zarr.open(path, zarr_format=2)", "pd.read_pickle(path)",
    "eval(text)", "exec(text)",
])
def test_the_scanner_flags_each_loader_that_can_run_code(snippet):
    assert violations(snippet)


@pytest.mark.parametrize("snippet", [
    "torch.load(path, map_location='cpu', weights_only=True)", "np.load(path)",
    "np.load(path, allow_pickle=False)", "yaml.safe_load(text)",
    "yaml.load(text, Loader=yaml.SafeLoader)", "zarr.open_group(path, mode='r', zarr_format=3)",
    "model.eval()", "safetensors.torch.load_file(path)",
])
def test_the_scanner_passes_the_safe_forms(snippet):
    assert violations(snippet) == []


def test_yaml_tags_do_not_construct_python_objects(tmp_path):
    marker = tmp_path / "ran"
    override = f'{{seed: !!python/object/apply:os.system ["touch {marker}"]}}'
    with pytest.raises(ValueError, match="not valid YAML"):
        load_scenario("wipe_incline_demo", override=override)
    assert not marker.exists()


class _Payload:
    """Unpickling this would create `marker` (what a malicious file would do instead)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_a_training_state_holding_an_object_is_refused_without_running_it(tmp_path):
    marker, path = tmp_path / "ran", tmp_path / "out.safetensors.train_state.pt"
    buffer = io.BytesIO()
    torch.save({"format": stage1.STATE_FORMAT, "version": stage1.STATE_VERSION,
                "payload": _Payload(marker)}, buffer)
    path.write_bytes(buffer.getvalue())
    with pytest.raises(ValueError, match=r"is not a readable Stage I training state \(UnpicklingError"):
        stage1._load_state(path, {})
    assert not marker.exists()
    path.write_bytes(buffer.getvalue()[:100])  # truncated
    with pytest.raises(ValueError, match="is not a readable Stage I training state"):
        stage1._load_state(path, {})
