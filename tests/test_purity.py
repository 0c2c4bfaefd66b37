"""The numerical core imports no I/O: no asyncio, sockets, files or pymavlink (STYLE.md #1)."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PURE = sorted(
    [*(ROOT / "pmpc_offboard" / "algorithm").glob("*.py")]
    + [ROOT / "sim_bridge" / "core" / n for n in ("physics.py", "scenario.py",
                                                   "scenario_overrides.py", "autopilot.py",
                                                   "simulation.py")]
)
FORBIDDEN = {"asyncio", "socket", "pymavlink", "mavsdk", "selectors", "threading_io", "subprocess",
             "sim_bridge.mavlink.vehicle", "pmpc_offboard.link", "pmpc_offboard.service"}


def _imports(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


@pytest.mark.parametrize("path", [p for p in PURE if p.exists()], ids=lambda p: p.name)
def test_pure_module_has_no_io_imports(path):
    bad = {n for n in _imports(path) if any(n == f or n.startswith(f + ".") for f in FORBIDDEN)}
    assert not bad, f"{path.name} imports {bad}"
    src = path.read_text()
    assert "open(" not in src.replace("isopen(", ""), f"{path.name} opens files"


def test_algorithm_never_imports_the_simulator():
    for p in (ROOT / "pmpc_offboard" / "algorithm").glob("*.py"):
        assert not any(n.startswith("sim_bridge") for n in _imports(p)), p.name
