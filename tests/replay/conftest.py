"""Shared fixtures for the replay tests: real logs and a synthetic flight with a known answer."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard.frames import quat_from_euler

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "flightlogs"
SAMPLE_ULG = FIXTURES / "pyulog_sample_px4_events.ulg"
BROWNOUT_ULG = FIXTURES / "frrs_battery_brownout.ulg"
MOTOR_FAILURE_ULG = FIXTURES / "frrs_motor_failure.ulg"
DRONEKIT_TLOG = FIXTURES / "dronekit_flight_replay.tlog"


@dataclass(frozen=True)
class Truth:
    """An analytic flight: a slow circle at 5 m altitude with a yaw sweep through ±π."""

    def pos(self, t: np.ndarray) -> np.ndarray:
        return np.stack([3.0 * np.cos(0.5 * t), 3.0 * np.sin(0.5 * t), -5.0 + 0.0 * t], axis=1)

    def vel(self, t: np.ndarray) -> np.ndarray:
        return np.stack([-1.5 * np.sin(0.5 * t), 1.5 * np.cos(0.5 * t), 0.0 * t], axis=1)

    def euler(self, t: np.ndarray) -> np.ndarray:
        roll = 0.1 * np.sin(0.8 * t)
        pitch = 0.08 * np.cos(0.6 * t)
        yaw = (2.5 + 0.4 * t + np.pi) % (2 * np.pi) - np.pi  # crosses ±π at t ≈ 1.6 s
        return np.stack([roll, pitch, yaw], axis=1)

    def euler_rates(self, t: np.ndarray) -> np.ndarray:
        return np.stack([0.08 * np.cos(0.8 * t), -0.048 * np.sin(0.6 * t), 0.4 + 0.0 * t], axis=1)

    def body_rates(self, t: np.ndarray) -> np.ndarray:
        from pmpc_offboard.frames import body_rates_from_euler_rates

        e, de = self.euler(t), self.euler_rates(t)
        return np.stack([body_rates_from_euler_rates(a, b) for a, b in zip(e, de, strict=True)])

    def quat(self, t: np.ndarray) -> np.ndarray:
        return np.stack([quat_from_euler(*row) for row in self.euler(t)])

    def thrust(self, t: np.ndarray) -> np.ndarray:
        return 0.5 + 0.05 * np.sin(t)


@pytest.fixture
def truth() -> Truth:
    return Truth()
