"""Replay throughput benchmark: how much faster than its flight a log is read, resampled, fitted."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from pmpc_offboard.errors import LogFormatError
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


#: [x real time] the replay reading target: a log is read and resampled this much faster than
#: the flight it covers
READ_SPEEDUP_TARGET = 20.0


def replay_bench(
    logs: Sequence[str | Path],
    rate_hz: float = 50.0,
    repeats: int = 3,
    fit: bool = False,
    emit: Callable[[str], None] = lambda line: None,
) -> tuple[list[ReadTiming], list[FitTiming], bool]:
    """Time reading (and with ``fit`` the replay fit of) every log; emit the tables as text.

    Returns (read timings, fit timings, every read at least :data:`READ_SPEEDUP_TARGET` x real
    time). A log that cannot be fitted (``LogFormatError``) gets a ``skipped`` row.
    """
    rows = [measure_read(p, rate_hz, repeats) for p in logs]
    emit(f"{'log':34s} {'fmt':5s} {'flight s':>9s} {'air s':>7s} {'wall s':>7s} {'x real':>8s}")
    for r in rows:
        name = Path(r.path).name[:34]
        emit(
            f"{name:34s} {r.format:5s} {r.flight_s:9.1f} {r.airborne_s:7.1f} {r.wall_s:7.3f}"
            f" {r.speedup:8.0f}"
        )
    fits: list[FitTiming] = []
    if fit:
        emit(f"\n{'fit':34s} {'flight s':>9s} {'wall s':>7s} {'x real':>7s} {'learned m':>10s}"
             f" {'nominal m':>10s}")
        for p in logs:
            try:
                f = measure_fit(p, rate_hz=rate_hz)
            except LogFormatError as exc:
                emit(f"{Path(p).name[:34]:34s} skipped: {str(exc)[-60:]}")
                continue
            fits.append(f)
            emit(f"{Path(p).name[:34]:34s} {f.flight_s:9.1f} {f.wall_s:7.2f} {f.speedup:7.1f}"
                 f" {f.learned_nstep_error:10.4f} {f.nominal_nstep_error:10.4f}")
    return rows, fits, all(r.speedup >= READ_SPEEDUP_TARGET for r in rows)
