"""Replay throughput: how much faster than the flight a log is read and resampled (issue #6)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from pmpc_offboard.replay.detect import read_log
from pmpc_offboard.replay.fit import FitConfig, replay_fit


@dataclass(frozen=True)
class ReadTiming:
    """Wall time of one ``read_log`` against the flight it covers."""

    path: str
    format: str
    wall_s: float  #: [s] best wall time of read + resample over the repeats
    flight_s: float  #: [s] span of the uniform time base
    airborne_s: float  #: [s] total duration of the used segments
    samples: int  #: samples of the uniform time base
    speedup: float  #: flight_s / wall_s (>= 20 is the target)

    def as_dict(self) -> dict[str, Any]:
        """Return the fields as a JSON-ready dict."""
        return asdict(self)


def measure_read(
    path: str | Path,
    rate_hz: float = 50.0,
    repeats: int = 3,
    clock: Callable[[], float] = time.perf_counter,
) -> ReadTiming:
    """Return the best-of-``repeats`` timing of reading and resampling one log at ``rate_hz``.

    ``clock`` [s] times each read (injectable: a test's fake clock).
    """
    best = float("inf")
    series = None
    for _ in range(max(1, repeats)):
        t0 = clock()
        series = read_log(path, rate_hz=rate_hz)
        best = min(best, clock() - t0)
    assert series is not None
    return ReadTiming(
        path=str(path),
        format=series.format,
        wall_s=best,
        flight_s=series.duration_s,
        airborne_s=series.airborne_duration_s,
        samples=int(series.t_s.size),
        speedup=series.duration_s / best if best > 0 else float("inf"),
    )


@dataclass(frozen=True)
class FitTiming:
    """Wall time of one ``replay_fit`` (pool + learner + error evaluation) against the flight."""

    path: str
    wall_s: float  #: [s] wall time of the fit (reading excluded)
    airborne_s: float  #: [s] airborne time replayed
    flight_s: float  #: [s] span of the log's time base
    speedup: float  #: flight_s / wall_s
    learned_nstep_error: float  #: [m]
    nominal_nstep_error: float  #: [m]

    def as_dict(self) -> dict[str, Any]:
        """Return the fields as a JSON-ready dict."""
        return asdict(self)


def measure_fit(path: str | Path, cfg: FitConfig | None = None, rate_hz: float = 50.0) -> FitTiming:
    """Return the timing and headline errors of a replay fit of one log."""
    series = read_log(path, rate_hz=rate_hz)
    t0 = time.perf_counter()
    res = replay_fit(series, cfg)
    wall = time.perf_counter() - t0
    return FitTiming(
        path=str(path),
        wall_s=wall,
        airborne_s=series.airborne_duration_s,
        flight_s=series.duration_s,
        speedup=series.duration_s / wall if wall > 0 else float("inf"),
        learned_nstep_error=float(res.summary["learned_nstep_error"]),
        nominal_nstep_error=float(res.summary["nominal_nstep_error"]),
    )
