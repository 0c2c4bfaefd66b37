"""One control tick as a ``controller.csv`` row: its state, inputs, safety flags and step result."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pmpc_offboard.service.recorder import TickRecord
from pmpc_offboard.service.safety import SafetyFlag
from pmpc_offboard.service.state_assembly import AssembledState
from pmpc_offboard.service.step_result import float_or_nan, status_name, step_field

FloatArray = NDArray[np.float64]


def flag_names(flags: int) -> str:
    """Return the names of the safety flags set, comma-separated."""
    return ",".join(f.name for f in SafetyFlag if f.value and flags & f and f.name)


def tick_record(
    *,
    st: AssembledState | None,
    x: FloatArray,
    t: float,
    kind: str,
    u_raw: FloatArray,
    u_sent: FloatArray,
    flags: int,
    res: Any,
    step_s: float,
    latency_s: float,
    miss: bool,
    input_delay_s: float = math.nan,
    vehicle: tuple[str, str, bool, bool],
    t_traj: float | None,
    ref: FloatArray,
) -> TickRecord:
    """Return the row of one tick (``TickRecord`` names the fields and their units).

    ``vehicle`` is (supervisor phase, vehicle mode, armed, in air) at the tick; ``t_traj`` [s]
    the trajectory time (None outside tracking) and ``ref`` [m NED] the reference position.
    """
    phase, mode, armed, in_air = vehicle
    return TickRecord(
        t_vehicle_s=t,
        t_traj_s=math.nan if t_traj is None else t_traj,
        phase=phase,
        mode=mode,
        armed=armed,
        in_air=in_air,
        offboard=mode.upper() == "OFFBOARD",
        kind=kind,
        state=tuple(float(v) for v in x),
        ref_pos_ned_m=(float(ref[0]), float(ref[1]), float(ref[2])),
        u_raw=tuple(float(v) for v in u_raw),  # type: ignore[arg-type]
        u_sent=tuple(float(v) for v in u_sent),  # type: ignore[arg-type]
        safety_flags=flags,
        status=status_name(step_field(res, "status", None)),
        model_source=str(step_field(res, "model_source", "")),
        model_version=int(step_field(res, "model_version", -1)),
        pred_err_m=float_or_nan(step_field(res, "onestep_pred_error_m", None)),
        pool_size=int(step_field(res, "pool_size", -1)),
        step_ms=step_s * 1e3,
        latency_ms=latency_s * 1e3,
        pos_age_s=st.pos_age_s if st is not None else math.nan,
        att_age_s=st.att_age_s if st is not None else math.nan,
        deadline_miss=miss,
        input_delay_s=input_delay_s,
    )
