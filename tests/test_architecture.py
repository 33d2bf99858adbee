"""DESIGN.md invariant 3: the dynamics core imports no socket, thread, clock, logging or Rerun."""

import ast
from pathlib import Path

import pytest

CORE = ["oscillators", "estimator", "geometry", "channel", "motion", "tracks", "formation",
        "integrate", "topology", "metrics", "simulate", "kernel", "scenario", "stability",
        # the swarm's sans-I/O parts: what crosses the wire, the MAVLink codec, adapters
        "exchange", "wire", "protocol", "vehicle", "safety"]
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


def test_library_code_uses_the_generated_codec_not_mavutil():
    """Issue 4: pymavlink.dialects.v20 in library code; mavutil (sockets, threads,
    its own parser state) only in tests and tools."""
    root = Path(__file__).resolve().parents[1]
    for path in [*(root / "chaoslink").glob("*.py"), *(root / "sitl").glob("*.py")]:
        text = path.read_text()
        assert "mavutil" not in text, path
