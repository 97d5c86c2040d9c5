"""The README's Python examples, as a user copies them: their imports resolve and the formation
engine's example runs (a user stuck at an ImportError on the first line has no example)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```$", README.read_text(), flags=re.DOTALL | re.MULTILINE)


def test_the_readme_has_its_examples():
    assert len(python_blocks()) >= 2


@pytest.mark.parametrize("block", python_blocks(), ids=lambda block: block.splitlines()[0])
def test_every_import_of_an_example_resolves(block: str):
    imports = [
        node for node in ast.parse(block).body if isinstance(node, ast.Import | ast.ImportFrom)
    ]
    assert imports
    exec(compile(ast.Module(body=imports, type_ignores=[]), "README.md", "exec"), {})


def test_the_formation_engines_example_runs_and_its_result_has_what_it_names():
    (block,) = [block for block in python_blocks() if "optimize_formation(" in block]
    namespace: dict[str, object] = {}
    exec(compile(block, "README.md", "exec"), namespace)
    result = namespace["result"]
    assert result.success
    assert result.slots.shape == (3, 2)
    assert len(result.mirror_ambiguous) == 3
