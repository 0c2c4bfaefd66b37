"""``FlightConfig``: everything the offboard daemon needs for one flight, typed, frozen, validated.

Built from a plain dict (a parsed TOML table) with :meth:`FlightConfig.from_dict`; unknown keys
and out-of-range values raise :class:`~pmpc_offboard.errors.ConfigError` naming the field.
The learner/MPC settings stay a plain mapping (``pmpc``) handed to ``PMPCConfig`` by the runner,
so this module does not depend on the algorithm's config layout.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pmpc_offboard.algorithm.layout import Interface
from pmpc_offboard.config import dataclass_from_dict, load_toml
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.service.safety import SafetyLimits

#: Allowed values of :attr:`FlightConfig.takeoff`.
TAKEOFF_MODES = ("px4",)
#: ``[fly]`` keys of the safety limits -> their key in ``[fly.safety]`` (``SafetyLimits``).
MOVED_TO_SAFETY = {
    "tilt_max_rad": "tilt_max_rad", "thrust_min_norm": "thrust_min_norm",
    "thrust_max_norm": "thrust_max_norm", "rate_max_rad_s": "rate_max_rad_s",
    "geofence_min_ned_m": "geofence_min_ned_m", "geofence_max_ned_m": "geofence_max_ned_m",
    "geofence_brake_m_s2": "brake_m_s2", "altitude_floor_m": "altitude_floor_m",
}


def _finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ConfigError(f"{name} must be finite, got {value!r}")


@dataclass(frozen=True)
class FlightConfig:
    """One flight of the offboard daemon; SI units, NED frame."""

    #: [Hz] control rate, ticks clocked by vehicle time (50 default, 100 possible).
    rate_hz: float = 50.0
    #: control interface: ``attitude`` (q + thrust) or ``rates`` (body rates + thrust).
    interface: Interface = Interface.ATTITUDE
    #: reference trajectory name for ``references.reference_from_name`` (``helix`` = eq. 27).
    trajectory: str = "helix"
    #: keyword parameters of the trajectory (e.g. ``{"z0_m": -1.0}``).
    trajectory_params: dict[str, Any] = field(default_factory=dict)
    #: a QGroundControl ``.plan`` file flown as the reference (trajectory ``plan``); trajectory
    #: ``mission`` downloads the vehicle's mission instead (``service/mission_setup.py``).
    plan_path: str | None = None
    #: [s] tracking duration (trajectory time; the paper's experiment runs 40 s).
    duration_s: float = 40.0
    #: built-in simulator scenario name (``paper``, ``nominal``...; ignored for real vehicles).
    scenario: str = "paper"
    #: seed of the simulator scenario and the learner.
    seed: int = 0
    #: the limits no outgoing setpoint crosses (TOML table ``[fly.safety]``, ``SafetyLimits``
    #: fields): tilt (35°; PX4 MPC_TILTMAX_AIR is 45°, we stay lower), normalised thrust range,
    #: body-rate norm, the geofence box (NED, relative to the local origin) and its braking
    #: acceleration, and the altitude floor ``altitude_floor_m`` [m] above the take-off ground
    #: (PX4's local origin, 0.3 m): the MPC keeps every predicted state above it (a soft
    #: constraint), the safety filter never lets the vehicle descend near it, and a breach
    #: (``floor_breach_margin_m`` below it) or ground contact in flight is a safety stop (land,
    #: exit status 4). None: no floor (ground contact is still a safety stop). The floor must lie
    #: below 0.8 x the take-off height and below the reference.
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    #: [m] how far below the altitude floor the vehicle may dip before it is a breach.
    floor_breach_margin_m: float = 0.1
    #: stale state: after this many control periods without fresh telemetry -> hold setpoint.
    stale_hold_periods: int = 3
    #: [s] stale beyond this -> stop commanding and let PX4's own failsafe act (COM_OF_LOSS_T).
    stale_limit_s: float = 1.0
    #: [s] how long setpoints are streamed before the switch to OFFBOARD (PX4 needs > 1 s).
    prestream_s: float = 1.5
    #: [m] take-off altitude above the local origin (positive up).
    takeoff_alt_m: float = 1.0
    #: how the take-off is flown: ``px4`` = AUTO.TAKEOFF, then OFFBOARD in the air.
    takeoff: str = "px4"
    #: [m/s] speed of the approach from the take-off point to the reference start.
    approach_speed_m_s: float = 0.5
    #: [s] vehicle time at which tracking starts (trajectory time 0). None: right after an
    #: approach from the take-off point to the trajectory's start. When set, the vehicle holds
    #: its take-off point until then and the built-in simulator starts its scenario clock at the
    #: same instant, so t_traj, scenario events and metric phases line up with the in-process
    #: reproduction (which starts hovering 1 m above the origin at t = 0).
    track_start_s: float | None = None
    #: land and disarm at the end of the track (False: switch to hold and leave it to the pilot).
    land_at_end: bool = True
    #: must be True to arm anything that is not the built-in simulator.
    confirm_real_vehicle: bool = False
    #: opt-in resume path (a daemon restarted mid-flight): a vehicle found
    #: armed and in the air in PX4's Hold (AUTO_LOITER) is taken back without an ARM or a
    #: take-off (pre-stream holding the current position, OFFBOARD, hold, approach, track,
    #: land); refused in AUTO_LAND/AUTO_RTL, while landing or descending, in a pilot's mode.
    #: False: an armed vehicle is always refused (``supervisor.py``). A vehicle found disarmed
    #: on the ground is flown normally either way.
    resume_airborne: bool = False
    #: run ``ParallelMPC.step`` in a dedicated worker thread (True) or inline on the event loop.
    step_in_thread: bool = True
    #: delay compensation (``ParallelMPC.step(input_delay_s=...)``): the setpoint acts the
    #: measured receive -> send latency plus this much [s] after its telemetry sample
    #: (telemetry and setpoint transport, the autopilot picking it up). ``delay_compensation``
    #: False: plan and learn as if setpoints acted at the sample instants (measured: a 5–12 ms
    #: delay then biases the learned input gains; docs/design.md). Never used in lockstep.
    transport_delay_s: float = 0.002
    delay_compensation: bool = True
    #: run the parallel MPC (pool and learner included) in a child process in real time, so the
    #: step does not share an interpreter lock with the event loop (``controller_process.py``;
    #: docs/performance.md has both placements measured). Lockstep flights keep it in a thread.
    controller_process: bool = True
    #: [s] wall-clock watchdog: a control tick taking longer than this is logged as a stall.
    watchdog_stall_s: float = 0.5
    #: abort (land) when more than this fraction of the last 50 tick boundaries was lost to steps
    #: over budget while tracking (the step cannot keep the rate; > 1 disables). Measured with
    #: the abort off: at 100 Hz on a 2-core machine 36 % of PMPC's steps ran over budget and the
    #: vehicle diverged after the push; at 50 Hz about 1 % do (docs/performance.md).
    overrun_abort_fraction: float = 0.25
    #: [s] timeouts of the supervisor's phases (wall/vehicle time, see Supervisor).
    connect_timeout_s: float = 15.0
    phase_timeout_s: float = 30.0
    #: built-in simulator: time mode ``lockstep`` or ``realtime``, and speed factor for realtime.
    sim_time_mode: str = "lockstep"
    sim_speed: float = 1.0
    #: built-in simulator: noise of the state estimate it reports, ``px4`` (default: white noise
    #: of 1 σ 2 cm position, 5 cm/s velocity, 0.5° attitude, 0.02 rad/s Euler rates, seeded by
    #: ``seed``, as PX4 SITL and real vehicles always have) or ``off`` (the exact state), and
    #: [s] the estimate's lag behind the true state (0..0.5). PX4 SITL and real vehicles bring
    #: their own estimator: both are ignored there.
    sim_sensor_noise: str = "px4"
    sim_estimator_delay_s: float = 0.0
    #: ``PMPCConfig`` fields as a plain table (passed to the algorithm's config by the runner).
    pmpc: dict[str, Any] = field(default_factory=dict)
    #: the nominal model's airframe: ``QuadrotorParams`` fields (``mass_kg``, ``thrust_min_n``,
    #: ``thrust_max_n``, inertia, inner-loop constants). A real vehicle must describe itself
    #: here (default: the paper's airframe); the built-in simulator fills it from its airframe.
    vehicle: dict[str, Any] = field(default_factory=dict)
    #: relative error applied to the nominal parameters when flying the built-in simulator
    #: (paper Sec. 4: 5 %, seeded), so that the learner has something to learn; never applied
    #: to a real vehicle, whose nominal model is ``vehicle`` as given.
    sim_model_error_fraction: float = 0.05
    #: a ``replay --mode fit`` checkpoint (model.npz) whose experience warm-starts the learner
    #: (its pool seeds the experience pool and is fitted before take-off; gated as usual)
    model_path: str | None = None

    def __post_init__(self) -> None:
        """Validate every field; ConfigError names the first bad one."""
        for name in (
            "rate_hz", "duration_s", "stale_limit_s", "prestream_s", "takeoff_alt_m",
            "approach_speed_m_s", "watchdog_stall_s", "connect_timeout_s", "phase_timeout_s",
            "sim_speed", "overrun_abort_fraction",
        ):
            _finite(name, float(getattr(self, name)))
        if not isinstance(self.interface, Interface):
            try:
                object.__setattr__(self, "interface", Interface(self.interface))
            except ValueError as exc:
                raise ConfigError(f"interface: {self.interface!r} is not attitude|rates") from exc
        if self.interface is Interface.TORQUE:
            raise ConfigError("interface: torque is for the in-process reproduction only")
        if not (math.isfinite(self.transport_delay_s) and 0.0 <= self.transport_delay_s < 0.1):
            raise ConfigError(f"transport_delay_s must be in [0, 0.1) s, got "
                              f"{self.transport_delay_s!r}")
        if not 1.0 <= self.rate_hz <= 250.0:
            raise ConfigError(f"rate_hz must be in [1, 250], got {self.rate_hz}")
        if self.duration_s <= 0.0:
            raise ConfigError(f"duration_s must be > 0, got {self.duration_s}")
        if not isinstance(self.safety, SafetyLimits):
            raise ConfigError("safety must be a table of SafetyLimits fields")
        lo, hi = self.safety.geofence_min_ned_m, self.safety.geofence_max_ned_m
        floor = self.safety.altitude_floor_m
        if floor is not None and floor >= 0.8 * self.takeoff_alt_m:
            raise ConfigError(
                f"safety.altitude_floor_m ({floor} m) must be below 0.8 x takeoff_alt_m "
                f"({0.8 * self.takeoff_alt_m:.2f} m): OFFBOARD starts from that height")
        if not (math.isfinite(self.floor_breach_margin_m)
                and 0.0 < self.floor_breach_margin_m <= 1.0):
            raise ConfigError(f"floor_breach_margin_m must be in (0, 1] m, got "
                              f"{self.floor_breach_margin_m!r}")
        if not isinstance(self.stale_hold_periods, int) or self.stale_hold_periods < 1:
            raise ConfigError(
                f"stale_hold_periods must be an int >= 1, got {self.stale_hold_periods}"
            )
        if self.stale_limit_s <= self.stale_hold_periods / self.rate_hz:
            raise ConfigError("stale_limit_s must exceed stale_hold_periods control periods")
        if self.prestream_s <= 1.0:
            raise ConfigError(
                f"prestream_s must be > 1 s (PX4 offboard rule), got {self.prestream_s}"
            )
        if not 0.3 <= self.takeoff_alt_m <= 50.0:
            raise ConfigError(f"takeoff_alt_m must be in [0.3, 50], got {self.takeoff_alt_m}")
        if -self.takeoff_alt_m <= lo[2] or -self.takeoff_alt_m >= hi[2]:
            raise ConfigError("takeoff_alt_m must lie inside the geofence's altitude range")
        if self.takeoff not in TAKEOFF_MODES:
            raise ConfigError(f"takeoff must be one of {TAKEOFF_MODES}, got {self.takeoff!r}")
        if self.approach_speed_m_s <= 0.0:
            raise ConfigError("approach_speed_m_s must be > 0")
        if self.track_start_s is not None and not (
            math.isfinite(self.track_start_s) and 0.0 <= self.track_start_s <= 600.0
        ):
            raise ConfigError(f"track_start_s must be in [0, 600] s, got {self.track_start_s!r}")
        if self.sim_time_mode not in ("lockstep", "realtime"):
            raise ConfigError(
                f"sim_time_mode must be lockstep|realtime, got {self.sim_time_mode!r}"
            )
        from sim_bridge.core.simulation import (
            SensorNoise,  # validates the preset name and the delay
        )

        SensorNoise.preset(self.sim_sensor_noise, delay_s=self.sim_estimator_delay_s)
        if not 0.1 <= self.sim_speed <= 100.0:
            raise ConfigError(f"sim_speed must be in [0.1, 100], got {self.sim_speed}")
        if not 0.0 <= self.sim_model_error_fraction < 0.5:
            raise ConfigError("sim_model_error_fraction must be in [0, 0.5), got "
                              f"{self.sim_model_error_fraction}")
        if self.model_path is not None and not Path(self.model_path).is_file():
            raise ConfigError(f"model_path: checkpoint {self.model_path!r} does not exist")
        if not isinstance(self.vehicle, dict):
            raise ConfigError("vehicle must be a table of QuadrotorParams fields")
        if not self.overrun_abort_fraction > 0.0:
            raise ConfigError("overrun_abort_fraction must be > 0 (> 1 disables the abort)")
        for name in ("watchdog_stall_s", "connect_timeout_s", "phase_timeout_s"):
            if float(getattr(self, name)) <= 0.0:
                raise ConfigError(f"{name} must be > 0")
        if not isinstance(self.trajectory, str) or not self.trajectory:
            raise ConfigError("trajectory must be a non-empty name")
        if self.plan_path is not None and self.trajectory != "plan":
            object.__setattr__(self, "trajectory", "plan")
        if self.trajectory == "plan" and (
            not self.plan_path or not Path(self.plan_path).is_file()
        ):
            raise ConfigError(f"plan_path: plan file {self.plan_path!r} does not exist")
        if not isinstance(self.resume_airborne, bool):
            raise ConfigError(f"resume_airborne must be true or false, got "
                              f"{self.resume_airborne!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be an int >= 0, got {self.seed!r}")

    @property
    def period_s(self) -> float:
        """Return the control period in s."""
        return 1.0 / self.rate_hz

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FlightConfig:
        """Return a FlightConfig from a plain (TOML) table; ConfigError names a bad key.

        A safety limit written at the top of the table (where it was once read) is refused with
        the key it belongs under (``[fly.safety]``), so no limit is silently ignored.
        """
        moved = [k for k in d if k in MOVED_TO_SAFETY]
        if moved:
            names = ", ".join(f"{k} -> safety.{MOVED_TO_SAFETY[k]}" for k in moved)
            raise ConfigError(f"fly: safety limits go in the [fly.safety] table: {names}")
        return dataclass_from_dict(cls, d)

    @classmethod
    def from_toml(cls, path: str | Path) -> FlightConfig:
        """Return the FlightConfig of a TOML file's ``[fly]`` table (or of its top level)."""
        doc = load_toml(path)
        return cls.from_dict(doc.get("fly", doc))

    def with_given(self, **changes: Any) -> FlightConfig:
        """Return a copy with the ``changes`` that are not None (flags not given) applied.

        ``interface`` may be given by name; an unknown field is a ConfigError naming it.
        """
        given = {k: v for k, v in changes.items() if v is not None}
        if "interface" in given:
            given["interface"] = Interface(given["interface"])
        try:
            return replace(self, **given)
        except TypeError as exc:
            raise ConfigError(str(exc)) from exc
