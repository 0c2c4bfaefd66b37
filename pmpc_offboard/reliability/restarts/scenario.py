"""The restart soak's definition: how daemons are stopped and restarted, and what must hold.

``runner.run_restart_soak`` starts *one* built-in simulator
(``sim_bridge.mavlink.vehicle.SimVehicle``, real time, loopback UDP) and, against that same vehicle
for the whole run, a sequence of offboard daemons as subprocesses (``python -m pmpc_offboard.service
--connect udpin://127.0.0.1:P --confirm-real-vehicle``). Daemon 0 takes off and tracks a hover in
OFFBOARD; then the daemon is stopped and a new one started, ``restarts`` times:

- ``sigkill``: each daemon is killed with SIGKILL (no clean-up at all). The first kill leaves
  the vehicle in PX4's offboard-loss failsafe (``COM_OBL_RC_ACT``, default 5 = hold, so it
  stays in the air). Every restarted daemon must reconnect, see the vehicle armed and in the
  air, and take the documented path of ``service/resume_policy.py`` for that case: *refuse* ("the
  vehicle is already armed: land and disarm it first", outcome ``aborted``): no ARM, no mode
  command, no OFFBOARD. It is killed a seeded random time (``kill_window_s``) after it
  reconnected if it has not exited by itself. The failsafe is never fought: the vehicle stays
  in the failsafe's hold, armed, in the air, near the point it was holding.
- ``graceful``: each daemon gets SIGTERM after tracking for ``offboard_s``; the documented
  path is a landing (AUTO.LAND), the disarm, clean logs and exit status 0 (``interrupted``).
  The next daemon then finds the vehicle disarmed on the ground and flies a new flight: one
  arm per daemon, none while the vehicle is armed.
- ``resume``: every daemon runs with ``--resume-airborne``. Each is SIGKILLed while tracking
  (``offboard_s``), PX4's offboard-loss failsafe holds the vehicle (AUTO.LOITER), and the next
  daemon must take it back: reconnect, pre-stream, OFFBOARD holding the current position, hold,
  approach, track again, with no ARM and no take-off command (the vehicle is armed exactly once
  in the whole run, by daemon 0 from the ground). The last daemon gets SIGTERM instead: it lands
  and disarms like a normal flight, exits 0 and its summary.json says it resumed.

Measured per restart (``records.RestartRecord``): time from the spawn to the first command the
vehicle received from the new daemon (reconnected: it heard the vehicle and asked for its
streams), time to the first ``track`` row of its controller log (graceful) or the failsafe
outcome (sigkill), the position error after the recovery, ARM commands received, touchdowns,
and whether the daemon's flight directory is readable up to its end (controller.csv parses
with the recorder's header, the tlog scans with no corrupt frame, summary.json where the
daemon ended by itself).

Second arms are counted by the simulator itself (``command_tap.CommandTap``): every
MAV_CMD_COMPONENT_ARM_DISARM is recorded with the armed state before and after. Only 127.0.0.1
is used; the daemon port is ephemeral.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from pmpc_offboard.errors import ConfigError

#: [m] NED hover point every daemon flies (take-off altitude 1 m: no approach leg)
HOVER_NED_M = (0.0, 0.0, -1.0)
#: the supervisor's refusal when it finds the vehicle armed (service/supervisor.py)
ALREADY_ARMED = "already armed"
#: COM_OBL_RC_ACT values whose failsafe holds the vehicle in the air (0-2 position hold here,
#: 5 AUTO.LOITER); 3 (RTL) and 4 (LAND) end the flight, the case of test_process_faults.py
HOLD_ACTIONS = (0, 1, 2, 5)
#: [m] largest position error accepted after a recovery (PX4 hold / the new daemon's track)
MAX_RECOVERY_ERROR_M = 0.5
#: the resume path's phase name in summary.json (service/flight_outcome.py Phase.RESUME)
RESUME_PHASE = "resume"
#: [s] the controller log is flushed per row, the tlog every 0.5 s: what a kill may lose
MAX_CSV_GAP_S = 0.5
MAX_TLOG_GAP_S = 1.0


class RestartKind(StrEnum):
    """How each daemon is stopped before the next one starts."""

    SIGKILL = "sigkill"
    GRACEFUL = "graceful"
    RESUME = "resume"


@dataclass(frozen=True)
class RestartSoakConfig:
    """What :func:`run_restart_soak` does (module docstring)."""

    #: K: daemons started after the first one (each preceded by a stop of the previous one)
    restarts: int = 3
    kind: RestartKind = RestartKind.SIGKILL
    #: [s] how long a commanding daemon tracks (TRACK phase) before it is stopped
    offboard_s: float = 1.5
    #: [s] sigkill: a restarted daemon still running this long after it reconnected (uniform,
    #: seeded, in [0, kill_window_s]) is killed
    kill_window_s: float = 1.0
    #: [s] sigkill: vehicle watched after each restarted daemon is gone (failsafe hold)
    observe_s: float = 0.5
    #: the simulator's COM_OBL_RC_ACT (one of :data:`HOLD_ACTIONS`)
    offboard_loss_action: int = 5
    #: the simulator's named scenario (``sim_bridge.core.scenario``; e.g. ``wind`` makes the hold
    #: and the tracking work against gusts)
    scenario: str = "nominal"
    #: learn online in the daemons (False: nominal MPC, cheaper and without learner variance)
    learning: bool = False
    seed: int = 0
    #: [s] wall timeout of each wait (take-off to track, reconnect, landing)
    phase_timeout_s: float = 60.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", restart_kind(self.kind))
        if not (isinstance(self.restarts, int) and 1 <= self.restarts <= 1000):
            raise ConfigError(f"restarts must be an int in [1, 1000], got {self.restarts!r}")
        for name in ("offboard_s", "kill_window_s", "observe_s", "phase_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.phase_timeout_s < 5.0:
            raise ConfigError(f"phase_timeout_s must be >= 5 s, got {self.phase_timeout_s!r}")
        from sim_bridge.core.scenario import SCENARIO_NAMES

        if self.scenario not in SCENARIO_NAMES:
            raise ConfigError(f"scenario must be one of {SCENARIO_NAMES}, got {self.scenario!r}")
        if self.offboard_loss_action not in HOLD_ACTIONS:
            raise ConfigError(f"offboard_loss_action must be one of {HOLD_ACTIONS} (a failsafe "
                              f"that keeps the vehicle in the air), got "
                              f"{self.offboard_loss_action!r}")
        if self.kind is RestartKind.RESUME and self.offboard_loss_action != 5:
            raise ConfigError("offboard_loss_action must be 5 (AUTO.LOITER) for kind resume: "
                              "a daemon resumes only from PX4's Hold (service/resume_policy.py), "
                              f"got {self.offboard_loss_action!r}")


def restart_kind(v: Any) -> RestartKind:
    """Return ``v`` as a :class:`RestartKind` (ConfigError naming the kinds if it is none)."""
    try:
        return RestartKind(v)
    except ValueError as exc:
        raise ConfigError(f"kind must be one of {[k.value for k in RestartKind]}, got {v!r}") \
            from exc


def daemon_config_toml(cfg: RestartSoakConfig) -> str:
    """Return the ``[fly]`` TOML table every daemon of the run flies."""
    n, e, d = HOVER_NED_M
    lines = [
        "[fly]",
        'trajectory = "hover"',
        f"trajectory_params = {{ pos_ned_m = [{n}, {e}, {d}] }}",
        "duration_s = 3600.0",
        'scenario = "nominal"',
        f"seed = {cfg.seed}",
        f"takeoff_alt_m = {-d}",
        "confirm_real_vehicle = true",
    ]
    if not cfg.learning:
        lines.append('pmpc = { model_selection = "nominal", train_every_ticks = 0 }')
    return "\n".join(lines) + "\n"
