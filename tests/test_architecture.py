"""DESIGN.md invariant 3: the dynamics core imports no socket, thread, clock, logging or Rerun."""

import ast
from pathlib import Path

import pytest

CORE = ["oscillators", "estimator", "geometry", "channel", "motion", "tracks", "formation",
        "integrate", "topology", "metrics", "simulate", "kernel", "scenario", "stability"]
FORBIDDEN = {"socket", "threading", "time", "logging", "rerun", "asyncio", "selectors",
             "multiprocessing", "subprocess"}


@pytest.mark.parametrize("module", CORE)
def test_core_module_has_no_io_imports(module):
    path = Path(__file__).resolve().parents[1] / "chaoslink" / f"{module}.py"
    tree = ast.parse(path.read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            imported.add(node.module.split(".")[0])
    assert not imported & FORBIDDEN, imported & FORBIDDEN
