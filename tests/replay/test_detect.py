"""Format detection by content, and the errors of unusable inputs."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from pmpc_offboard.errors import LogFormatError
from pmpc_offboard.replay import detect_format, read_log
from tests.replay.conftest import DRONEKIT_TLOG, MOTOR_FAILURE_ULG


@pytest.mark.parametrize(
    ("src", "fmt"), [(MOTOR_FAILURE_ULG, "ulog"), (DRONEKIT_TLOG, "tlog")], ids=["ulg", "tlog"]
)
def test_detection_ignores_the_file_name(tmp_path: Path, src: Path, fmt: str) -> None:
    # GIVEN real logs renamed with misleading extensions
    for name in ("log.csv", "log.bin", "noext"):
        dst = tmp_path / name
        shutil.copy(src, dst)
        assert detect_format(dst) == fmt


def test_csv_is_detected_by_its_header(tmp_path: Path) -> None:
    f = tmp_path / "flight.log"
    f.write_text("t_s,x_n_m,y_e_m\n0,1,2\n")
    assert detect_format(f) == "csv"


def test_unknown_content_missing_path_and_empty_dir(tmp_path: Path) -> None:
    junk = tmp_path / "junk.ulg"
    junk.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(LogFormatError, match="unknown log format"):
        read_log(junk)
    with pytest.raises(LogFormatError, match="no such file"):
        read_log(tmp_path / "nope.ulg")
    empty_dir = tmp_path / "flight"
    empty_dir.mkdir()
    with pytest.raises(LogFormatError, match="without a flight log"):
        read_log(empty_dir)


def test_flight_directory_falls_back_to_its_tlog(tmp_path: Path) -> None:
    d = tmp_path / "flight"
    d.mkdir()
    shutil.copy(DRONEKIT_TLOG, d / "telemetry.tlog")
    s = read_log(d)
    assert s.format == "tlog" and s.frames_skipped == 1314


def test_empty_member_of_a_flight_directory(tmp_path: Path) -> None:
    d = tmp_path / "flight"
    d.mkdir()
    (d / "controller.csv").write_bytes(b"")
    with pytest.raises(LogFormatError, match="empty"):
        read_log(d)
