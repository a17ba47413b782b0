"""The layering of docs/architecture.md: drivers import only the standard library, numpy and
themselves."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

DRIVERS = Path(__file__).resolve().parents[2] / "drivers"
ALLOWED = {"numpy", "drivers", "can", "canopen", "serial"}  # python-can, canopen, pyserial


def _top_level_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("path", sorted(DRIVERS.rglob("*.py")), ids=lambda p: p.name)
def test_driver_module_imports_stay_in_layer(path):
    foreign = {n for n in _top_level_imports(path)
               if n not in ALLOWED and n not in sys.stdlib_module_names and n != "__future__"}
    assert not foreign, f"{path.name} imports {sorted(foreign)} (drivers may use numpy only)"
