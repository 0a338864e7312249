"""The README's Python examples run as written."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parent.parent / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_mentions_the_two_commands():
    """The README gives exactly the two set-up commands."""
    text = README.read_text()
    assert "make demo" in text and "make test" in text


def test_readme_python_example_runs():
    """The 'build your own diagram' example builds and simulates, holding the tasks."""
    blocks = _python_blocks()
    assert blocks, "the README should have a Python example"
    for block in blocks:
        namespace: dict = {}
        exec(compile(block, str(README), "exec"), namespace)
        if "simulator" in namespace:
            plant = namespace["plant"]
            ctx = plant.GetMyContextFromRoot(namespace["simulator"].get_context())
            q = plant.GetPositions(ctx)
            assert np.all(np.isfinite(q))
            assert np.abs(q - namespace["scenario"].q_initial).max() < 1e-3
