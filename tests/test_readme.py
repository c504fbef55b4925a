"""The README's Python example runs as written (it went stale once: the observation grew)."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_readme_python_example_runs():
    (example,) = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    namespace = {}
    exec(compile(example, "README.md example", "exec"), namespace)
    assert namespace["simulator"].get_context().get_time() == 1.0
