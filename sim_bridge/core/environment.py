"""The scenario's environment: seeded Dryden-like wind and a LiPo battery that sags and drains."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from pmpc_offboard.errors import ConfigError
from sim_bridge.core.scenario_values import Vec3, finite_number, finite_vec3

#: [s] sample period of the wind field (linear interpolation between samples).
WIND_GRID_S: Final = 0.01


@dataclass(frozen=True)
class Wind:
    """Constant wind plus a seeded Dryden-like gust, both in NED [m/s] (air velocity over ground).

    The gust on each axis is a sum of ``n_components`` sines at log-spaced frequencies in
    [0.05, 10] rad/s with amplitudes from the Dryden longitudinal spectrum
    Φ(Ω) ∝ 1 / (1 + (L Ω / V)²) (L = ``gust_length_m``, V = ``airspeed_m_s``) and random phases
    from the scenario seed, scaled so its RMS is ``gust_rms_m_s``. Both parts ramp in linearly
    over ``ramp_s`` from ``start_s``. A sum of sines is evaluable at any t, so ``conditions``
    stays a pure function of time.
    """

    mean_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_rms_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_length_m: float = 50.0
    airspeed_m_s: float = 5.0
    start_s: float = 0.0
    ramp_s: float = 1.0
    n_components: int = 12

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean_ned_m_s",
                           finite_vec3("Wind", "mean_ned_m_s", self.mean_ned_m_s))
        rms = finite_vec3("Wind", "gust_rms_m_s", self.gust_rms_m_s)
        if any(v < 0.0 for v in rms):
            raise ConfigError(f"Wind.gust_rms_m_s must be >= 0, got {rms}")
        object.__setattr__(self, "gust_rms_m_s", rms)
        if any(abs(v) > 30.0 for v in self.mean_ned_m_s) or any(v > 15.0 for v in rms):
            raise ConfigError("Wind.mean_ned_m_s beyond ±30 m/s or gust_rms_m_s beyond 15 m/s")
        for name in ("gust_length_m", "airspeed_m_s"):
            v = finite_number("Wind", name, getattr(self, name))
            if v <= 0.0:
                raise ConfigError(f"Wind.{name} must be > 0, got {v}")
            object.__setattr__(self, name, v)
        for name in ("start_s", "ramp_s"):
            v = finite_number("Wind", name, getattr(self, name))
            if v < 0.0:
                raise ConfigError(f"Wind.{name} must be >= 0, got {v}")
            object.__setattr__(self, name, v)
        n = self.n_components
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 200:
            raise ConfigError(f"Wind.n_components must be an int in [1, 200], got {n!r}")


class WindField:
    """The evaluable wind of one ``Wind`` and seed."""

    def __init__(self, wind: Wind, seed: int) -> None:
        self.wind = wind
        rng = np.random.default_rng(seed)
        freqs = np.geomspace(0.05, 10.0, wind.n_components)
        d_omega = np.gradient(freqs)
        corner = wind.airspeed_m_s / wind.gust_length_m
        psd = d_omega / (1.0 + (freqs / corner) ** 2)
        unit_amp = np.sqrt(2.0 * psd / psd.sum())  # Σ a²/2 = 1: unit RMS
        self._axes: list[list[tuple[float, float, float]]] = []
        for rms in wind.gust_rms_m_s:
            phases = rng.uniform(0.0, 2.0 * math.pi, wind.n_components)
            self._axes.append(
                [
                    (float(rms * a), float(w), float(ph))
                    for a, w, ph in zip(unit_amp, freqs, phases, strict=True)
                    if rms > 0.0
                ]
            )

        self._k = -(2**62)
        self._w0: Vec3 = (0.0, 0.0, 0.0)
        self._w1: Vec3 = (0.0, 0.0, 0.0)

    def exact(self, t_s: float) -> Vec3:
        """Return the wind [m/s, NED] at ``t_s`` [s] from the sum of sines itself."""
        w = self.wind
        if t_s < w.start_s:
            return (0.0, 0.0, 0.0)
        ramp = 1.0 if w.ramp_s == 0.0 else min(1.0, (t_s - w.start_s) / w.ramp_s)
        out = []
        for mean, comps in zip(w.mean_ned_m_s, self._axes, strict=True):
            gust = 0.0
            for a, om, ph in comps:
                gust += a * math.sin(om * t_s + ph)
            out.append(ramp * (mean + gust))
        return (out[0], out[1], out[2])

    def at(self, t_s: float) -> Vec3:
        """Return the wind [m/s, NED] at ``t_s`` [s], linear between 100 Hz samples of ``exact``.

        The gusts' highest frequency is 10 rad/s, so the interpolation error is below 0.2 %;
        it keeps a 1 kHz caller from evaluating dozens of sines per step. Pure in t.
        """
        h = WIND_GRID_S
        k = math.floor(t_s / h)
        if k != self._k:
            self._w0 = self._w1 if k == self._k + 1 else self.exact(k * h)
            self._w1 = self.exact((k + 1) * h)
            self._k = k
        a = t_s / h - k
        w0, w1 = self._w0, self._w1
        return (
            w0[0] + a * (w1[0] - w0[0]),
            w0[1] + a * (w1[1] - w0[1]),
            w0[2] + a * (w1[2] - w0[2]),
        )


#: LiPo open-circuit voltage per cell [V] against state of charge (piecewise linear).
_LIPO_OCV: Final = ((0.0, 3.30), (0.1, 3.60), (0.2, 3.70), (0.5, 3.80), (0.8, 3.95), (1.0, 4.20))


@dataclass(frozen=True)
class Battery:
    """A LiPo pack: V = cells · OCV(SoC) − I R, with current I = I_idle + k · total thrust.

    ``battery_scale`` = V / (cells · 4.2 V), clipped to [0.3, 1]: motor speed scales with
    voltage (ω_max ∝ K_v V), so thrust at full command falls as the pack sags and drains.
    Defaults: a 1S 250 mAh pack; hover (0.68 N) draws ≈ 2.3 A and sags ≈ 4 % at once, then
    drains ≈ 15 % of capacity per minute.
    """

    cells: int = 1
    capacity_mah: float = 250.0
    internal_resistance_ohm: float = 0.08
    current_per_thrust_a_n: float = 3.0
    idle_current_a: float = 0.2
    initial_soc: float = 1.0

    def __post_init__(self) -> None:
        c = self.cells
        if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= 12:
            raise ConfigError(f"Battery.cells must be an int in [1, 12], got {self.cells!r}")
        for name in ("capacity_mah",):
            v = finite_number("Battery", name, getattr(self, name))
            if v <= 0.0:
                raise ConfigError(f"Battery.{name} must be > 0, got {v}")
            object.__setattr__(self, name, v)
        for name in ("internal_resistance_ohm", "current_per_thrust_a_n", "idle_current_a"):
            v = finite_number("Battery", name, getattr(self, name))
            if v < 0.0:
                raise ConfigError(f"Battery.{name} must be >= 0, got {v}")
            object.__setattr__(self, name, v)
        soc = finite_number("Battery", "initial_soc", self.initial_soc)
        if not 0.0 <= soc <= 1.0:
            raise ConfigError(f"Battery.initial_soc must be in [0, 1], got {soc}")
        object.__setattr__(self, "initial_soc", soc)

    @property
    def full_voltage_v(self) -> float:
        """Return the unloaded voltage [V] of a full pack."""
        return self.cells * _LIPO_OCV[-1][1]

    def open_circuit_voltage_v(self, soc: float) -> float:
        """Return the unloaded pack voltage [V] at state of charge ``soc`` ∈ [0, 1]."""
        s = min(1.0, max(0.0, soc))
        for (s0, v0), (s1, v1) in itertools.pairwise(_LIPO_OCV):
            if s <= s1:
                return self.cells * (v0 + (v1 - v0) * (s - s0) / (s1 - s0))
        return self.cells * _LIPO_OCV[-1][1]
