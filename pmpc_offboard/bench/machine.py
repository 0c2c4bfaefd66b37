"""The machine and the versions every benchmark figure is measured on."""

from __future__ import annotations

import importlib
import os
import platform
from typing import Any

_PACKAGES = ("numpy", "scipy", "torch", "qpsolvers", "clarabel", "osqp", "casadi")


def cpu_model() -> str:
    """Return the CPU model name from /proc/cpuinfo (``platform.processor()`` elsewhere)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def package_version(name: str) -> str | None:
    """Return the installed version of a package, or None when it is not importable."""
    try:
        mod = importlib.import_module(name)
    except ImportError:
        return None
    version = getattr(mod, "__version__", None)
    if version is None:
        try:
            from importlib.metadata import version as dist_version

            version = dist_version(name)
        except Exception:  # a package without metadata still counts as present
            version = "unknown"
    return str(version)


def machine_info() -> dict[str, Any]:
    """Return CPU model, core counts, load, OS, Python and the versions of the numerical stack."""
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    usable: int | None
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "load_avg_1_5_15": load,
        "os": platform.platform(),
        "python": platform.python_version(),
        "versions": {name: package_version(name) for name in _PACKAGES},
    }


def machine_line(info: dict[str, Any]) -> str:
    """Return a one-line description of ``machine_info()`` for tables."""
    v = info.get("versions", {})
    parts = ", ".join(f"{k} {val}" for k, val in v.items() if val is not None)
    return (f"{info.get('cpu')} ({info.get('cores')} cores, load {info.get('load_avg_1_5_15')}); "
            f"Python {info.get('python')}; {parts}")
