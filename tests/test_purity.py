"""The pure cores import no I/O: no asyncio, sockets, threads, clocks, processes, files or MAVLink.

Every module of the simulator's core (``sim_bridge/core``) and of ``pmpc_offboard/algorithm``,
found by walking the packages, so a new module is checked without editing this file. The
algorithm has named exemptions (``ALGORITHM_EXEMPT``), each one still needed, so a stale one
fails too.
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
ALGORITHM = sorted((ROOT / "pmpc_offboard" / "algorithm").rglob("*.py"))
SIM_CORE = sorted((ROOT / "sim_bridge" / "core").rglob("*.py"))

#: Imports that do I/O, wait, read a clock or speak MAVLink.
_IO = {"asyncio", "socket", "selectors", "subprocess", "multiprocessing", "pymavlink", "mavsdk",
       "pmpc_offboard.link", "pmpc_offboard.service", "sim_bridge.mavlink"}
#: threads, clocks and files on top of ``_IO`` (the algorithm is steppable: its caller owns time;
#: ``io`` stays allowed for in-memory text, ``io.open`` is caught as opening a file)
ALGORITHM_FORBIDDEN = _IO | {"threading", "concurrent", "time", "os", "pathlib", "shutil",
                             "tempfile", "pmpc_offboard.learning"}
#: (module, import) the algorithm may still make, with why; nothing else
ALGORITHM_EXEMPT = {
    # the default clock of the MPC's solve timing (``time_fn=time.perf_counter``), until the
    # solver's module takes its clock from the caller like everything else here
    ("ltv_mpc.py", "time"),
}
SIM_CORE_FORBIDDEN = _IO | {
    "threading", "concurrent", "time", "os", "io", "pathlib", "shutil", "tempfile",
    # the core is the bottom layer: nothing above it
    "sim_bridge.cli", "sim_bridge.demo", "sim_bridge.bench", "pmpc_offboard.replay",
    "pmpc_offboard.experiment", "pmpc_offboard.campaign", "pmpc_offboard.reliability",
    "pmpc_offboard.bench", "pmpc_offboard.commands", "pmpc_offboard.cli",
}

#: Everything the simulator's core may import (anything else needs a reason to be added here).
SIM_CORE_ALLOWED = {
    "__future__", "bisect", "collections", "collections.abc", "dataclasses", "enum",
    "functools", "itertools", "logging", "math", "numbers", "operator", "re", "struct", "typing",
    "zlib", "numpy", "numpy.typing", "pmpc_offboard.algorithm.layout", "pmpc_offboard.constants",
    "pmpc_offboard.errors", "pmpc_offboard.frames", "pmpc_offboard.geodesy",
    "pmpc_offboard.px4_modes", "pmpc_offboard.mavlink_enums",
}
#: The shared wire-number modules the core imports; they import nothing but these.
SHARED_WIRE_MODULES = [ROOT / "pmpc_offboard" / "px4_modes.py",
                       ROOT / "pmpc_offboard" / "mavlink_enums.py"]
_SHARED_WIRE_ALLOWED = {"__future__", "enum", "typing", "pmpc_offboard.errors"}


def _imports(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            # ``from sim_bridge import mavlink`` names the module in the imported names
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def _opens_files(path: pathlib.Path) -> bool:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) \
                else ""
            if name in ("open", "read_text", "write_text", "read_bytes", "write_bytes"):
                return True
    return False


def _forbidden(path: pathlib.Path, forbidden: set[str]) -> set[str]:
    return {n for n in _imports(path) if any(n == f or n.startswith(f + ".") for f in forbidden)}


def test_the_simulator_core_is_found() -> None:
    # the walk must see the core's packages (a moved core would silently check nothing)
    names = {p.relative_to(ROOT / "sim_bridge" / "core").as_posix() for p in SIM_CORE}
    assert {"physics.py", "simulation.py", "scenario.py", "navigator.py",
            "autopilot/stack.py", "autopilot/commander.py"} <= names


@pytest.mark.parametrize("path", SIM_CORE, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_simulator_core_module_does_no_io(path: pathlib.Path) -> None:
    bad = _forbidden(path, SIM_CORE_FORBIDDEN)
    assert not bad, f"{path.name} imports {bad}"
    assert not _opens_files(path), f"{path.name} opens files"
    tree = ast.parse(path.read_text(encoding="utf-8"))
    modules = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names} | {
        n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    others = {m for m in modules if m not in SIM_CORE_ALLOWED and m != "sim_bridge.core"
              and not m.startswith("sim_bridge.core.")}
    assert not others, f"{path.name} imports {others}, not on the core's list"


@pytest.mark.parametrize("path", SHARED_WIRE_MODULES, ids=lambda p: p.name)
def test_shared_wire_modules_are_pure(path: pathlib.Path) -> None:
    # the simulator's core and the daemon take MAVLink's and PX4's numbers from these
    bad = {n for n in _imports(path)
           if not any(n == a or n.startswith(a + ".") for a in _SHARED_WIRE_ALLOWED)}
    assert not bad, f"{path.name} imports {bad}"
    assert not _opens_files(path), f"{path.name} opens files"


def _algorithm_name(path: pathlib.Path) -> str:
    return path.relative_to(ROOT / "pmpc_offboard" / "algorithm").as_posix()


def test_the_algorithm_is_found() -> None:
    names = {_algorithm_name(p) for p in ALGORITHM}
    assert {"artificial_system.py", "parallel_mpc.py", "learning_law.py", "quadrotor.py"} <= names


@pytest.mark.parametrize("path", ALGORITHM, ids=_algorithm_name)
def test_algorithm_module_does_no_io(path: pathlib.Path) -> None:
    name = _algorithm_name(path)
    bad = {n for n in _forbidden(path, ALGORITHM_FORBIDDEN)
           if (name, n.split(".")[0]) not in ALGORITHM_EXEMPT}
    assert not bad, f"{name} imports {bad}"
    assert not _opens_files(path), f"{name} opens files"


def test_every_algorithm_exemption_is_still_needed() -> None:
    # an exemption whose import is gone must be deleted (it would let the import come back)
    by_name = {_algorithm_name(p): p for p in ALGORITHM}
    for name, module in sorted(ALGORITHM_EXEMPT):
        assert name in by_name, f"exempt {name} does not exist"
        used = {n.split(".")[0] for n in _forbidden(by_name[name], ALGORITHM_FORBIDDEN)}
        assert module in used, f"{name} no longer imports {module}: delete its exemption"


def test_algorithm_never_imports_the_simulator() -> None:
    for p in ALGORITHM:
        assert not any(n.startswith("sim_bridge") for n in _imports(p)), p.name


def test_the_checks_catch_what_they_forbid(tmp_path: pathlib.Path) -> None:
    # GIVEN modules that read the clock, start a thread, speak MAVLink or open a file
    cases = {
        "clock.py": "import time\n",
        "thread.py": "from threading import Thread\n",
        "edge.py": "from sim_bridge import mavlink\n",
        "files.py": "def f(p):\n    return p.read_text()\n",
        "opens.py": "def f(n):\n    with open(n) as fh:\n        return fh.read()\n",
    }
    for name, src in cases.items():
        (tmp_path / name).write_text(src, encoding="utf-8")
    # THEN each is caught by the simulator core's checks and the algorithm's
    for name in ("clock.py", "thread.py", "edge.py"):
        assert _forbidden(tmp_path / name, SIM_CORE_FORBIDDEN), name
    # AND the clock and the thread by the algorithm's
    for name in ("clock.py", "thread.py"):
        assert _forbidden(tmp_path / name, ALGORITHM_FORBIDDEN), name
    for name in ("files.py", "opens.py"):
        assert _opens_files(tmp_path / name), name
