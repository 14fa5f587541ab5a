"""``weedscout fly --camera sim`` against ``weedscout sitl-autopilot``, two commands in two
processes, as a user would run them against PX4 SITL."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from mission.frames import NED, ned_to_geodetic
from sitl.autopilot import DEFAULT_HOME, free_udp_port
from tests.companion.conftest import free_tcp_port

pytestmark = pytest.mark.slow


def test_fly_with_simulated_camera_against_the_mock_autopilot(tmp_path: Path) -> None:
    port = free_udp_port()
    corner = ned_to_geodetic(NED(-10.0, -10.0, 0.0), DEFAULT_HOME)
    config = tmp_path / "flight.toml"
    config.write_text(
        f"[field]\norigin_lat_deg = {corner.lat_deg}\norigin_lon_deg = {corner.lon_deg}\n"
        "width_m = 20.0\nheight_m = 20.0\n"
        "[mission]\nbudget_s = 14.0\ntakeoff_altitude_m = 6.0\nend_action = \"land\"\n"
        "[sensor]\nfit_altitudes_m = [2.0, 8.0, 16.0]\np_weed_given_weed = [0.97, 0.93, 0.7]\n"
        "p_weed_given_nonweed = [0.03, 0.05, 0.25]\nmax_altitude_m = 18.0\n"
        "fov_deg = [60.0, 46.83]\nrate_hz = 0.5\n"
        "[lattice]\nmin_altitude_m = 4.0\nmax_altitude_m = 12.0\nlevels = 3\npoints_at_min = 16\n"
        f"[telemetry]\nport = {free_tcp_port()}\n"
    )
    autopilot = subprocess.Popen(
        [sys.executable, "-m", "cli", "sitl-autopilot", "--api-link",
         f"udpout:127.0.0.1:{port}", "--no-gcs-link", "--heartbeat-rate-hz", "10",
         "--param", "MPC_LAND_SPEED=2", "--status-interval-s", "0"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    try:
        done = subprocess.run(
            [sys.executable, "-m", "cli", "fly", "--connect",
             f"udpin://127.0.0.1:{port}", "--config", str(config), "--camera", "sim",
             "--weeds", "15", "--out", str(tmp_path / "records"), "--quiet"],
            capture_output=True, text=True, timeout=180, check=False,
        )
    finally:
        autopilot.send_signal(signal.SIGTERM)
        _, autopilot_log = autopilot.communicate(timeout=20)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "budget spent -> land" in done.stdout
    directory = Path(done.stdout.split("records:")[1].strip())
    summary = json.loads((directory / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert summary["results"]["measurements"] >= 5
    assert summary["results"]["detections"] > 0
    assert autopilot.returncode == 0, autopilot_log[-2000:]
