"""The simulated vehicle in-process: plant + scenario + PX4-like autopilot, stepped at 1 kHz.

``Simulation`` composes ``physics.QuadrotorPlant`` (eq. (1) plus the effects it leaves out),
``scenario.Scenario`` (true parameters, disturbances, wind, battery as functions of time) and
``autopilot.Autopilot`` (commander, position / attitude / rate controllers, mixer). One ``step()``
is one physics step: the autopilot's inner loops run every step, its position loop and commander
at ``AutopilotParams.pos_loop_rate_hz`` (PX4 runs mc_pos_control slower than the rate loop).

Pure and deterministic: no clock, no I/O; optional estimator noise and delay (``SensorNoise``)
are seeded (off by default: the autopilot and telemetry see the true state). The MAVLink front
end (``sim_bridge.vehicle``) and the in-process experiments drive the same object. Cost: about
0.1 ms per step on this machine, most of it the RK4 of the plant (``tools/bench_sim.py``
measures it).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.mavlink_enums import MavLandedState
from sim_bridge.core.airframe import NO_DISTURBANCE, Airframe, Disturbance, Effects, TrueParams
from sim_bridge.core.autopilot.modes import FlightMode
from sim_bridge.core.autopilot.params import AutopilotParams
from sim_bridge.core.autopilot.stack import Autopilot
from sim_bridge.core.physics import QuadrotorPlant
from sim_bridge.core.rotor_maps import hover_omega_rad_s
from sim_bridge.core.scenario import Scenario
from sim_bridge.core.scenario_events import Impulse

FloatArray = NDArray[np.float64]

__all__ = ["NOMINAL_CELL_VOLTAGE_V", "SENSOR_NOISE_PRESETS", "SensorNoise", "Simulation"]

#: [V] battery voltage reported when the scenario has no battery model (a full 1S LiPo).
NOMINAL_CELL_VOLTAGE_V = 4.2


#: Names of :meth:`SensorNoise.preset`.
SENSOR_NOISE_PRESETS = ("off", "px4")


@dataclass(frozen=True)
class SensorNoise:
    """What the vehicle's state estimator gets wrong: white noise and an optional delay.

    The estimate ``Simulation.estimate`` is the true 12-state ``delay_s`` ago plus zero-mean
    Gaussian white noise of these standard deviations, drawn afresh every physics step from
    the simulation's seed. It is what the autopilot's controllers fly on and what telemetry
    reports (PX4's controllers and its MAVLink streams both use the EKF2 output). All zero:
    the exact state, as before any noise option existed.
    """

    pos_m: float = 0.0  #: [m] on NED position
    vel_m_s: float = 0.0  #: [m/s] on NED velocity
    euler_rad: float = 0.0  #: [rad] on roll, pitch, yaw
    euler_rate_rad_s: float = 0.0  #: [rad/s] on the Euler-angle rates
    #: [s] the estimate lags the true state by this much (rounded to whole physics steps)
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("pos_m", "vel_m_s", "euler_rad", "euler_rate_rad_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                math.isfinite(v) and 0.0 <= v <= 10.0
            ):
                raise ConfigError(f"SensorNoise.{name}: {v!r} must be finite and in [0, 10]")
        d = self.delay_s
        if isinstance(d, bool) or not isinstance(d, int | float) or not (
            math.isfinite(d) and 0.0 <= d <= 0.5
        ):
            raise ConfigError(f"SensorNoise.delay_s: {d!r} must be finite and in [0, 0.5] s")

    @classmethod
    def px4(cls, delay_s: float = 0.0) -> SensorNoise:
        """Return PX4-like estimator noise: 2 cm, 5 cm/s, 0.5°, 0.02 rad/s (1 σ), ``delay_s``.

        The order of EKF2's output noise on a small multicopter in steady flight (position and
        velocity fused from GNSS or vision, attitude from the IMU).
        """
        return cls(pos_m=0.02, vel_m_s=0.05, euler_rad=math.radians(0.5),
                   euler_rate_rad_s=0.02, delay_s=delay_s)

    @classmethod
    def preset(cls, name: str, delay_s: float = 0.0) -> SensorNoise:
        """Return the noise called ``name``: 'off' (exact state) or 'px4' (:meth:`px4`)."""
        if name == "off":
            return cls(delay_s=delay_s)
        if name == "px4":
            return cls.px4(delay_s)
        raise ConfigError(f"sensor noise: unknown preset {name!r}; choose from "
                          f"{', '.join(SENSOR_NOISE_PRESETS)}")

    @property
    def enabled(self) -> bool:
        """Return True if the estimate differs from the true state (noise or delay)."""
        return any((self.pos_m, self.vel_m_s, self.euler_rad, self.euler_rate_rad_s,
                    self.delay_s))

    def sigma12(self) -> FloatArray:
        """Return the per-component standard deviation of the 12-state S."""
        return np.repeat([self.pos_m, self.vel_m_s, self.euler_rad, self.euler_rate_rad_s], 3)


class Simulation:
    """Plant + scenario + autopilot stepped at the physics rate (default 1 kHz)."""

    def __init__(
        self,
        airframe: Airframe | None = None,
        effects: Effects | None = None,
        scenario: Scenario | None = None,
        autopilot_params: AutopilotParams | None = None,
        physics_dt_s: float = 1e-3,
        seed: int = 0,
        *,
        sensor_noise: SensorNoise | None = None,
        x0: ArrayLike | None = None,
    ) -> None:
        """Build the simulation, the vehicle disarmed on the ground (or at ``x0``).

        ``airframe`` default: the paper's (Sec. 4); ``effects`` default ``Effects.all()``;
        ``scenario`` default: nothing changes (``Scenario("nominal")``); ``seed`` drives the
        sensor noise only (the scenario carries its own seed).
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ConfigError(f"seed: {seed!r} must be an int >= 0")
        dt = float(physics_dt_s)
        if not (math.isfinite(dt) and 1e-4 <= dt <= 0.01):
            raise ConfigError(f"physics_dt_s: {physics_dt_s!r} must be in [1e-4, 0.01] s")
        self.airframe = airframe if airframe is not None else Airframe()
        self.effects = effects if effects is not None else Effects.all()
        nominal = TrueParams.nominal(self.airframe)
        self.scenario = scenario if scenario is not None else Scenario("nominal", nominal=nominal)
        if not isinstance(self.scenario, Scenario):
            raise ConfigError(f"scenario: {type(self.scenario).__name__} is not a Scenario")
        self.physics_dt_s = dt
        self.seed = int(seed)
        self.sensor_noise = sensor_noise if sensor_noise is not None else SensorNoise()
        self.plant = QuadrotorPlant(self.airframe, self.effects, dt_s=dt)
        self.autopilot = Autopilot(autopilot_params, self.airframe)
        # the disturbance is a constant unless the scenario has wind or impulses, the true
        # parameters unless it has dynamics changes or a battery: skip what cannot change
        self._dist_varies = self.scenario.wind is not None or any(
            isinstance(e, Impulse) for e in self.scenario.events
        )
        self._params_vary = self.scenario.battery is not None or bool(
            self.scenario.change_times_s
        )
        self._rng = np.random.default_rng(self.seed)
        self._sigma = self.sensor_noise.sigma12()
        self._noisy = self.sensor_noise.enabled
        #: past true states for the estimator delay, newest last (delay steps + 1 of them)
        self._delay_steps = round(self.sensor_noise.delay_s / dt)
        self._history: deque[FloatArray] = deque(maxlen=self._delay_steps + 1)
        #: the estimate of the current state (x16: estimated S, true rotor speeds)
        self._meas: FloatArray = np.zeros(16)
        self._x: FloatArray = np.zeros(16)
        self._step_index = 0
        self._t0_s = 0.0
        self._scenario_start_s = 0.0
        self._v_prev = (0.0, 0.0, 0.0)
        self._params: TrueParams = nominal
        self._disturbance: Disturbance = NO_DISTURBANCE
        self.reset(x0)

    # ------------------------------------------------------------------ control
    def reset(
        self,
        x16: ArrayLike | None = None,
        *,
        in_air: bool = False,
        scenario_start_s: float = 0.0,
    ) -> FloatArray:
        """Restart at t = 0 (scenario battery too); return the state.

        ``scenario_start_s`` [s] >= 0 delays the scenario's clock: its event times count from
        that simulation time, so an experiment can pre-roll (e.g. the > 1 s setpoint stream PX4
        needs before OFFBOARD) and start its own t = 0, with the scenario, after it.

        ``x16`` None: on the ground at the origin, disarmed. ``in_air=True`` starts flying at
        ``x16`` (default: hovering 2 m above the origin, rotors at the hover speed), armed and
        holding position in AUTO.LOITER: the start of the in-process experiments.
        """
        self.scenario.reset()
        t0 = float(scenario_start_s)
        if not (math.isfinite(t0) and t0 >= 0.0):
            raise ConfigError(f"scenario_start_s: {scenario_start_s!r} must be finite and >= 0")
        self._step_index = 0
        self._t0_s = 0.0
        self._scenario_start_s = t0
        self._rng = np.random.default_rng(self.seed)
        if in_air and x16 is None:
            x = np.zeros(16)
            x[2] = self.airframe.ground_z_ned_m - 2.0
            x[12:] = hover_omega_rad_s(self.airframe, self.scenario.params_at(0.0))
            x16 = x
        state = self.plant.reset(x16)
        self._x = state.copy()
        self._history.clear()
        self._refresh_estimate()
        self.autopilot.reset(0.0, state, in_air=in_air)
        self._v_prev = (0.0, 0.0, 0.0)
        self._refresh_conditions(0.0, force=True)
        return state

    def _refresh_estimate(self) -> None:
        """Draw the estimate of the current state (``SensorNoise``: delayed, plus white noise)."""
        if not self._noisy:
            return
        x = self._x
        self._history.append(x[:12].copy())
        meas = x.copy()
        meas[:12] = self._history[0] + self._rng.normal(0.0, 1.0, 12) * self._sigma
        for i in (6, 8):  # roll and yaw stay in [-pi, pi) like the true state's
            meas[i] = (meas[i] + math.pi) % (2.0 * math.pi) - math.pi
        self._meas = meas

    @property
    def t_s(self) -> float:
        """Return [s] the simulation time."""
        return self._t0_s + self._step_index * self.physics_dt_s

    @property
    def state(self) -> FloatArray:
        """Return the true plant state x16 (copy): S in NED/FRD, then ω_1..ω_4 [rad/s]."""
        return self.plant.state

    @property
    def estimate(self) -> FloatArray:
        """Return the estimated 12-state S now (copy): what the autopilot and telemetry use.

        The true state without ``SensorNoise``; else the true state ``delay_s`` ago plus the
        noise drawn for this physics step (the same draw the autopilot's next update uses).
        """
        src = self._meas if self._noisy else self._x
        return np.array(src[:12])

    def true_params(self) -> TrueParams:
        """Return the true parameters acting now (scenario changes and battery included)."""
        return self._params

    def disturbance(self) -> Disturbance:
        """Return the external disturbance acting now (impulses and wind)."""
        return self._disturbance

    def _refresh_conditions(self, t: float, force: bool = False) -> None:
        ts = t - self._scenario_start_s
        if force or self._params_vary:
            self._params = self.scenario.params_at(ts)
        if force or self._dist_varies:
            self._disturbance = self.scenario.disturbance_at(ts)

    def step(self) -> FloatArray:
        """Advance one physics step; return the new state x16.

        Order: scenario conditions at t -> autopilot.update(t, measured state) -> plant RK4 step
        over [t, t + dt] -> battery integrates the thrust of that step.
        """
        dt = self.physics_dt_s
        t = self.t_s
        plant = self.plant
        x = self._x
        omega = self.autopilot.update(t, self._meas if self._noisy else x, dt, self._params)
        self._v_prev = (x[3], x[4], x[5])
        new = plant.step(omega, self._params, self._disturbance)
        self._x = new
        self._step_index += 1
        if self._noisy:
            self._refresh_estimate()
        if self.scenario.battery is not None:
            self.scenario.step_battery(dt, plant.total_thrust_n)
        self._refresh_conditions(self.t_s)
        return new.copy()

    def advance(self, duration_s: float) -> FloatArray:
        """Step for ``duration_s`` [s] (rounded to whole physics steps); return the state."""
        d = float(duration_s)
        if not (math.isfinite(d) and d >= 0.0):
            raise InputError(f"duration_s: {duration_s!r} must be finite and >= 0")
        n = round(d / self.physics_dt_s)
        step = self.step
        for _ in range(n):
            step()
        return self.state

    def advance_until(
        self, condition: Callable[[Simulation], bool], timeout_s: float, check_every_s: float = 0.01
    ) -> bool:
        """Step until ``condition(self)`` is true (checked every ``check_every_s``) or timeout.

        Returns True if the condition became true within ``timeout_s`` [s] of simulated time.
        """
        timeout = float(timeout_s)
        every = float(check_every_s)
        if not (math.isfinite(timeout) and timeout >= 0.0):
            raise InputError(f"timeout_s: {timeout_s!r} must be finite and >= 0")
        if not (math.isfinite(every) and every > 0.0):
            raise InputError(f"check_every_s: {check_every_s!r} must be finite and > 0")
        n_check = max(1, round(every / self.physics_dt_s))
        end = self.t_s + timeout
        if condition(self):
            return True
        while self.t_s < end - 1e-9:
            for _ in range(n_check):
                self.step()
            if condition(self):
                return True
        return False

    # ------------------------------------------------------------------ cheap getters
    @property
    def pos_ned_m(self) -> FloatArray:
        """Return [m] the NED position."""
        return self.plant.state[0:3]

    @property
    def vel_ned_m_s(self) -> FloatArray:
        """Return [m/s] the NED velocity."""
        return self.plant.state[3:6]

    @property
    def euler_rad(self) -> FloatArray:
        """Return [rad] ZYX Euler angles roll, pitch, yaw of the FRD body."""
        return self.plant.state[6:9]

    @property
    def attitude_q_wxyz(self) -> FloatArray:
        """Return the attitude quaternion [w, x, y, z] (FRD -> NED) for ATTITUDE_QUATERNION."""
        r, p, y = self.plant.state[6:9]
        cr, sr = math.cos(0.5 * r), math.sin(0.5 * r)
        cp, sp = math.cos(0.5 * p), math.sin(0.5 * p)
        cy, sy = math.cos(0.5 * y), math.sin(0.5 * y)
        return np.array([
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ])

    @property
    def body_rates_frd_rad_s(self) -> FloatArray:
        """Return [rad/s] FRD body rates p, q, r (from the Euler-angle rates of the state)."""
        x = self.plant.state
        r, p = x[6], x[7]
        dphi, dth, dpsi = x[9], x[10], x[11]
        cr, sr, cp, sp = math.cos(r), math.sin(r), math.cos(p), math.sin(p)
        return np.array([dphi - sp * dpsi, cr * dth + sr * cp * dpsi, -sr * dth + cr * cp * dpsi])

    @property
    def acc_ned_m_s2(self) -> FloatArray:
        """Return [m/s²] the NED acceleration over the last step (finite difference)."""
        if self._step_index == 0:
            return np.zeros(3)
        return np.asarray((self._x[3:6] - np.array(self._v_prev)) / self.physics_dt_s)

    @property
    def specific_force_frd_m_s2(self) -> FloatArray:
        """Return [m/s²] what an accelerometer reads (HIGHRES_IMU xacc..zacc): Rᵀ (a − g e_z).

        At rest and level it reads (0, 0, −g).
        """
        x = self.plant.state
        r, p, y = x[6], x[7], x[8]
        cr, sr, cp, sp = math.cos(r), math.sin(r), math.cos(p), math.sin(p)
        cy, sy = math.cos(y), math.sin(y)
        rot = np.array([
            [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
            [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
            [-sp, sr * cp, cr * cp],
        ])
        f_ned = self.acc_ned_m_s2 - np.array([0.0, 0.0, self.airframe.gravity_m_s2])
        return np.asarray(rot.T @ f_ned)

    @property
    def rotor_speeds_rad_s(self) -> FloatArray:
        """Return [rad/s] the four rotor speeds of the plant state (PX4 motor order)."""
        return self.plant.state[12:16]

    @property
    def battery_voltage_v(self) -> float:
        """Return [V] the loaded battery voltage (4.2 V without a battery model)."""
        if self.scenario.battery is None:
            return NOMINAL_CELL_VOLTAGE_V
        return float(self.scenario.battery_voltage_v)

    @property
    def battery_current_a(self) -> float:
        """Return [A] the battery current (NaN without a battery model)."""
        if self.scenario.battery is None:
            return math.nan
        return float(self.scenario.battery_current_a)

    @property
    def battery_remaining(self) -> float:
        """Return the battery state of charge 0..1 (1 without a battery model)."""
        return float(self.scenario.battery_soc)

    @property
    def landed_state(self) -> MavLandedState:
        """Return the autopilot's land-detector state (EXTENDED_SYS_STATE.landed_state)."""
        return self.autopilot.landed_state

    @property
    def on_ground(self) -> bool:
        """Return True while the plant rests on the ground (physical contact, not the detector)."""
        return self.plant.landed

    @property
    def armed(self) -> bool:
        """Return True when the autopilot is armed."""
        return self.autopilot.armed

    @property
    def mode(self) -> FlightMode:
        """Return the autopilot's flight mode."""
        return self.autopilot.mode
