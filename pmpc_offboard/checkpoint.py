"""The model checkpoint format: an experience pool and its learner's configuration in one file.

A checkpoint is an ``.npz`` with the pool of eq. (7) as three arrays — ``s`` (n, 12) S_k,
``u`` (n, 4) U_k, ``s_next`` (n, 12) S_{k+1}, oldest transition first — and ``meta``, a JSON
string with the format version (:data:`CHECKPOINT_FORMAT`), the control interface, the sample
period ``dt_s`` [s], the learner's configuration (``LearnerConfig`` fields), the nominal model's
parameters of eq. (1) a residual learner corrects (``QuadrotorParams`` fields), the learned
model's version, the pool's first sequence number and the source it came from.

No weights are stored: the learner is refitted on the pool when loaded (a least-squares fit is a
function of the pool, so with the default learner the refit reproduces the saved model).
``replay --mode fit`` writes its final pool (``DIR/model.npz``), every flight its live pool at
teardown (:data:`FLIGHT_CHECKPOINT`), and ``fly --model`` / ``replay --mode shadow --model``
start from either. The format is described in docs/output-formats.md ("Model checkpoint").
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np

from pmpc_offboard.algorithm.artificial_system import ArtificialSystem
from pmpc_offboard.algorithm.experience_pool import PoolSnapshot
from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.algorithm.learner_config import LearnerConfig
from pmpc_offboard.algorithm.quadrotor import QuadrotorParams, nominal_model
from pmpc_offboard.errors import ConfigError, LogFormatError

_LOG = logging.getLogger(__name__)

#: Format and version written into every checkpoint's ``meta``; a reader refuses other values.
CHECKPOINT_FORMAT = "pmpc-offboard/pool-checkpoint/1"

#: File name of the checkpoint every flight leaves in its directory
#: (``fly --model DIR/model.ckpt`` starts from it).
FLIGHT_CHECKPOINT = "model.ckpt"


def write_checkpoint(
    path: str | Path,
    snapshot: PoolSnapshot,
    *,
    interface: str,
    dt_s: float,
    learner_config: LearnerConfig,
    nominal_params: QuadrotorParams | None,
    model_version: int,
    source: str | None,
) -> Path:
    """Write a pool checkpoint (.npz: the pool of eq. (7) + the learner's config); return its path.

    The file is written next to ``path`` and renamed into place, so a reader never sees half a
    checkpoint. ``nominal_params``: the nominal model of eq. (1) a residual learner corrects
    (None: the paper's defaults).
    """
    p = Path(path)
    meta = {
        "format": CHECKPOINT_FORMAT,
        "interface": str(Interface(interface).value),
        "dt_s": float(dt_s),
        "learner": asdict(learner_config),
        "nominal_params": asdict(nominal_params or QuadrotorParams()),
        "model_version": int(model_version),
        "pool_first_seq": int(snapshot.first_seq),
        "source": source,
    }
    tmp = p.with_name(p.name + ".tmp")
    with tmp.open("wb") as f:
        np.savez(
            f, s=snapshot.s, u=snapshot.u, s_next=snapshot.s_next,
            meta=np.array(json.dumps(meta)),
        )  # fmt: skip
    tmp.replace(p)
    return p


def save_flight_checkpoint(path: str | Path, pmpc: Any, source: str | None = None) -> str | None:
    """Write a flight's experience pool as a checkpoint; return the file name, or None.

    ``pmpc``: the flight's ``ParallelMPC`` after its learner worker stopped. The checkpoint has
    the format of ``replay --mode fit`` (:func:`write_checkpoint`): the live pool's snapshot (its
    latest ≤ 𝒩 transitions, Alg. 3 steps 7–12), the learner's configuration and the nominal
    parameters its residual corrects — no refit here; ``load_checkpoint`` refits on the pool.
    None (nothing written) when the flight had no learner or fewer transitions than the
    learner's ``min_samples``; a failure to write is logged as a warning, never raised (the
    flight's exit matters more than its checkpoint).
    """
    try:
        learner = getattr(pmpc, "learner", None)
        if learner is None:
            return None
        snap = pmpc.pool.snapshot()
        if len(snap) < learner.config.min_samples:
            _LOG.info("no checkpoint: %d transitions in the pool (min_samples %d)",
                      len(snap), learner.config.min_samples)  # fmt: skip
            return None
        _, version, _ = pmpc.model_in_use
        p = write_checkpoint(
            path,
            snap,
            interface=str(Interface(pmpc.config.mpc.interface).value),
            dt_s=float(pmpc.dt_s),
            learner_config=learner.config,
            nominal_params=getattr(pmpc.nominal, "params", None),
            model_version=int(version),
            source=source,
        )
        return p.name
    except Exception as exc:  # never break the flight's exit (docstring)
        _LOG.warning("could not write the flight checkpoint %s: %r", path, exc)
        return None


def load_checkpoint(path: str | Path) -> tuple[ArtificialSystem, PoolSnapshot]:
    """Return a learner refitted on a checkpoint's pool (its model = the saved final model).

    With the residual target the nominal model is rebuilt from the saved (calibrated) params.

    Raises ``LogFormatError`` if the file is not a pool checkpoint of this project.
    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            snap = PoolSnapshot(z["s"], z["u"], z["s_next"], int(meta.get("pool_first_seq", 0)))
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise LogFormatError(f"{p}: not a pmpc-offboard model checkpoint ({exc})") from exc
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise LogFormatError(f"{p}: unknown checkpoint format {meta.get('format')!r}")
    known = {f.name for f in fields(LearnerConfig)}
    lc = {k: v for k, v in meta["learner"].items() if k in known}
    if "mlp_hidden" in lc:
        lc["mlp_hidden"] = tuple(lc["mlp_hidden"])
    try:
        lcfg = LearnerConfig(**lc)
    except ConfigError as exc:  # e.g. an MLP checkpoint without torch (the [mlp] extra)
        raise ConfigError(f"{p}: {exc}") from exc
    iface = Interface(meta["interface"])
    dt_s = float(meta["dt_s"])
    nominal = None
    if lcfg.target == "residual":
        pk = {f.name for f in fields(QuadrotorParams)}
        pp = {k: v for k, v in meta.get("nominal_params", {}).items() if k in pk}
        if "inertia_kg_m2" in pp:
            pp["inertia_kg_m2"] = tuple(pp["inertia_kg_m2"])
        nominal = nominal_model(iface, QuadrotorParams(**pp), dt_s)
    learner = ArtificialSystem(lcfg, interface=iface, dt_s=dt_s, nominal=nominal)
    learner.fit(snap)
    return learner, snap
