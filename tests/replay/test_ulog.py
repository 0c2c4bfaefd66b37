"""PX4 ULog reader on the real fixtures, field variants, truncation and empty files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pmpc_offboard.algorithm.layout import EULER_RATES, Z_D
from pmpc_offboard.errors import LogFormatError
from pmpc_offboard.replay import read_log
from pmpc_offboard.replay.build import build_series
from pmpc_offboard.replay.ulog import read_ulog, topics_to_raw, ulog_truncated_at
from tests.replay.conftest import BROWNOUT_ULG, MOTOR_FAILURE_ULG, SAMPLE_ULG

# (file, airborne seconds expected at least, at most) from the fixture README
ULOGS = [
    (SAMPLE_ULG, 9.0, 12.0),
    (BROWNOUT_ULG, 60.0, 70.0),
    (MOTOR_FAILURE_ULG, 30.0, 40.0),
]


@pytest.mark.parametrize(("path", "air_min_s", "air_max_s"), ULOGS, ids=lambda p: str(p)[-25:])
def test_real_ulogs_read_with_every_mode(path: Path, air_min_s: float, air_max_s: float) -> None:
    s = read_log(path)
    assert s.format == "ulog"
    assert s.available_modes == ("fit", "shadow", "report")
    assert air_min_s <= s.airborne_duration_s <= air_max_s
    inside = s.segment_id >= 0
    # State finite in the segments; airborne means above the ground (NED: z < 0 is up)
    assert np.isfinite(s.state[inside]).all()
    assert s.airborne[inside].all()
    # Commanded collective thrust is normalised and holds the vehicle up on average
    thr = s.u[inside, 0]
    thr = thr[np.isfinite(thr)]
    assert thr.size > 0.9 * inside.sum()
    assert thr.min() >= 0.0 and thr.max() <= 1.0
    assert 0.25 < np.median(thr) < 0.7
    # Euler-angle rates are small for these gentle flights (not e.g. deg/s)
    assert np.max(np.abs(s.state[inside][:, EULER_RATES])) < 5.0
    # Transitions are consecutive ticks of one segment
    sp, up, sn = s.transitions(s.segment_list[0])
    assert sp.shape[1] == 12 and up.shape[1] == 4 and np.array_equal(sp[1:], sn[:-1])


def test_old_topic_names_are_read() -> None:
    # GIVEN the older PX4 log: no vehicle_angular_velocity, no vehicle_thrust_setpoint
    s = read_ulog(MOTOR_FAILURE_ULG)
    # THEN rates and thrust come from the older topics / fields
    assert s.channel_sources["body_rates"] == "vehicle_attitude.rollspeed/pitchspeed/yawspeed"
    assert s.channel_sources["thrust"] == "vehicle_attitude_setpoint.thrust_body[2]"
    assert s.channel_sources["position_setpoint"] == "trajectory_setpoint.x/y/z"
    # The log starts in the air at 6.5-16.7 m
    inside = s.segment_id >= 0
    assert s.state[inside, Z_D].min() > -17.0 and s.state[inside, Z_D].max() < -6.0


def test_modern_topics_are_preferred() -> None:
    s = read_ulog(BROWNOUT_ULG)
    assert s.channel_sources["body_rates"] == "vehicle_angular_velocity.xyz"
    assert s.channel_sources["thrust"] == "vehicle_thrust_setpoint.xyz[2]"
    assert s.channel_sources["attitude_setpoint"] == "vehicle_attitude_setpoint.q_d"
    assert s.channel_sources["airborne"] == "vehicle_land_detected.landed"


def test_estimator_reset_in_flight_splits_the_sample_log() -> None:
    # The SITL sample's xy/z reset counters step once in the air
    s = read_ulog(SAMPLE_ULG)
    assert len(s.segment_list) == 2
    assert any("reset" in w for w in s.warnings)


class FakeTopics:
    """A TopicSource over dicts, to test field variants no fixture has."""

    def __init__(self, topics: dict[str, dict[str, np.ndarray]]) -> None:
        self.topics = topics

    def has(self, topic: str, *fields: str) -> bool:
        d = self.topics.get(topic)
        return d is not None and all(f in d for f in ("timestamp", *fields))

    def get(self, topic: str, *fields: str) -> tuple[np.ndarray, np.ndarray]:
        d = self.topics[topic]
        return d["timestamp"] * 1e-6, np.stack([d[f] for f in fields], axis=1)


def _old_px4_topics(n: int = 200) -> dict[str, dict[str, np.ndarray]]:
    ts = (np.arange(n) * 20_000 + 1_000_000).astype(float)  # 50 Hz, µs
    z = np.zeros(n)
    return {
        "vehicle_local_position": {
            "timestamp": ts, "x": z, "y": z, "z": z - 3.0, "vx": z, "vy": z, "vz": z,
        },
        "vehicle_attitude": {"timestamp": ts, "q[0]": z + 1, "q[1]": z, "q[2]": z, "q[3]": z},
        "sensor_combined": {"timestamp": ts, "gyro_rad[0]": z + 0.01, "gyro_rad[1]": z,
                            "gyro_rad[2]": z},
        "vehicle_attitude_setpoint": {"timestamp": ts, "roll_body": z + 0.05, "pitch_body": z,
                                      "yaw_body": z, "thrust": z + 0.45},
        "actuator_controls_0": {"timestamp": ts, "control[3]": z + 0.9},
        "vehicle_land_detected": {"timestamp": ts[:1], "landed": z[:1]},
    }  # fmt: skip


def test_field_variants_of_old_px4_versions() -> None:
    # GIVEN only the raw gyro, Euler attitude setpoints and the scalar thrust field
    raw = topics_to_raw(FakeTopics(_old_px4_topics()), "fake", "ulog")
    s = build_series(raw)
    assert s.channel_sources["body_rates"].startswith("sensor_combined.gyro_rad")
    assert s.channel_sources["attitude_setpoint"] == (
        "vehicle_attitude_setpoint.roll_body/pitch_body/yaw_body"
    )
    # the attitude setpoint's own thrust wins over actuator_controls_0
    assert s.channel_sources["thrust"] == "vehicle_attitude_setpoint.thrust"
    inside = s.segment_id >= 0
    assert np.allclose(s.u[inside, 0], 0.45) and np.allclose(s.u[inside, 1], 0.05)
    assert np.allclose(s.state[inside, 9], 0.01)  # level: Euler rate = body rate p


def test_actuator_controls_is_the_last_thrust_fallback() -> None:
    topics = _old_px4_topics()
    del topics["vehicle_attitude_setpoint"]["thrust"]
    s = build_series(topics_to_raw(FakeTopics(topics), "fake", "ulog"))
    assert s.channel_sources["thrust"] == "actuator_controls_0.control[3]"
    assert np.allclose(s.u[s.segment_id >= 0, 0], 0.9)


def test_missing_local_position_names_it() -> None:
    topics = _old_px4_topics()
    del topics["vehicle_local_position"]
    with pytest.raises(LogFormatError, match=r"missing position \(vehicle_local_position x,y,z\)"):
        build_series(topics_to_raw(FakeTopics(topics), "fake", "ulog"))


def test_truncated_mid_message_reads_what_is_there_with_a_warning(tmp_path: Path) -> None:
    # GIVEN a copy of a real log cut in the middle of a message
    data = BROWNOUT_ULG.read_bytes()
    assert ulog_truncated_at(data) is None
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) // 2 + 7])
    assert ulog_truncated_at(cut.read_bytes()) is not None
    # WHEN read THEN a partial series with a warning, shorter than the whole flight
    s = read_log(cut)
    assert any("truncated" in w for w in s.warnings)
    assert 10.0 < s.duration_s < read_log(BROWNOUT_ULG).duration_s


@pytest.mark.parametrize("n_bytes", [10, 3000])
def test_truncated_before_any_data_is_a_clear_error(tmp_path: Path, n_bytes: int) -> None:
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(SAMPLE_ULG.read_bytes()[:n_bytes])
    with pytest.raises(LogFormatError, match=r"truncated|no vehicle state"):
        read_log(cut)


def test_empty_file_is_a_clear_error(tmp_path: Path) -> None:
    empty = tmp_path / "empty.ulg"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError, match="empty"):
        read_log(empty)
    with pytest.raises(LogFormatError, match="empty"):
        read_ulog(empty)


def test_corrupt_regions_are_skipped_and_counted(tmp_path: Path) -> None:
    # GIVEN a real log with two 200-byte runs of garbage in the middle
    data = bytearray(BROWNOUT_ULG.read_bytes())
    rng = np.random.default_rng(0)
    for off in (1_000_000, 2_000_000):
        data[off : off + 200] = rng.integers(0, 255, 200, dtype=np.uint8).tobytes()
    bad = tmp_path / "corrupt.ulg"
    bad.write_bytes(bytes(data))
    # WHEN read THEN no error, both regions counted, not mistaken for a truncation
    s = read_log(bad)
    assert s.frames_skipped == 2
    assert not any("truncated" in w for w in s.warnings)
    assert s.airborne_duration_s > 60.0
