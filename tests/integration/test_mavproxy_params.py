"""MAVProxy (headless, a child process) connects to the simulator over loopback UDP and downloads
the parameters: its MAVLink FTP attempt is refused at once, so it falls back to the parameter list
without waiting for its FTP timeout."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import sys
from pathlib import Path

import pytest

from sim_bridge.mavlink.vehicle import LinkConfig, SimVehicle, VehicleConfig

pytest.importorskip("MAVProxy")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _mavproxy_param_download(state_dir: Path) -> tuple[float, list[str], SimVehicle]:
    """Return (s from 'Detected vehicle' to 'Received N parameters', MAVProxy's lines, vehicle)."""
    port = _free_udp_port()
    cfg = VehicleConfig(links=(LinkConfig(f"udpout://127.0.0.1:{port}", "gcs", "normal"),))
    lines: list[str] = []
    async with SimVehicle(cfg) as vehicle:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}",
            "--daemon", "--non-interactive", "--default-modules=param,ftp,mode,fence",
            f"--state-basedir={state_dir}", stdin=asyncio.subprocess.DEVNULL,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, cwd=state_dir)
        assert proc.stdout is not None
        loop = asyncio.get_running_loop()
        t_detect = t_params = None
        try:
            async with asyncio.timeout(45.0):
                while t_params is None:
                    raw = await proc.stdout.readline()
                    assert raw, f"MAVProxy exited: {lines}"
                    line = raw.decode(errors="replace").rstrip()
                    lines.append(line)
                    if "Detected vehicle" in line:
                        t_detect = loop.time()
                    if line.startswith("Received") and "parameters" in line:
                        t_params = loop.time()
        finally:
            with contextlib.suppress(ProcessLookupError):
                proc.terminate()
            await proc.wait()
    assert t_detect is not None and t_params is not None
    return t_params - t_detect, lines, vehicle


async def test_mavproxy_downloads_the_parameters_after_a_refused_ftp(tmp_path: Path) -> None:
    _, lines, vehicle = await _mavproxy_param_download(tmp_path)
    assert f"Received {vehicle.params.count} parameters" in lines
    assert vehicle.stats.rx["FILE_TRANSFER_PROTOCOL"] >= 1  # it tried FTP first ...
    assert vehicle.stats.tx["FILE_TRANSFER_PROTOCOL"] >= 1  # ... and was answered (NAK)
    assert vehicle.stats.rx["PARAM_REQUEST_LIST"] >= 1  # then fell back to the list
    assert not any("fence breach" in line for line in lines)  # SYS_STATUS geofence bit healthy


@pytest.mark.slow
async def test_mavproxy_parameter_download_takes_under_5_s(tmp_path: Path) -> None:
    elapsed, _, _ = await _mavproxy_param_download(tmp_path)
    assert elapsed < 5.0  # a silent FTP costs MAVProxy about 10 s before the fallback
