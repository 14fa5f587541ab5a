"""SET_POSITION_TARGET_* at 20 Hz from a process of its own, as an offboard computer sends them.

A process, not a thread of the test's: a test worker on a busy machine stalls for half a second
and more at times (its collector, the other threads of a mock autopilot in it), and a stream
that stalls with it is, to PX4's rules, a lost stream. The child imports nothing but pymavlink.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

__all__ = ["POSITION_ONLY", "SetpointStream"]

M = mavutil.mavlink
POSITION_ONLY = 4088  # x, y, z used; velocity, acceleration, force bit, yaw, yaw rate ignored
PERIOD_S = 0.05
START_TIMEOUT_S = 30.0


def _stream(port: int, fields: dict[str, Any], stop: Any, first: Any, last_sent: Any) -> None:
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=255, source_component=191
    )
    f = fields
    while True:
        if f["kind"] == "local":
            conn.mav.set_position_target_local_ned_send(
                0, 1, 1, f.get("frame", M.MAV_FRAME_LOCAL_NED), f.get("mask", POSITION_ONLY),
                *f.get("xyz", (0.0, 0.0, -3.0)), 0, 0, 0, *f.get("acc", (0, 0, 0)), 0, 0,
            )
        else:
            lat, lon, alt = f["lla"]
            conn.mav.set_position_target_global_int_send(
                0, 1, 1, f.get("frame", M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT),
                f.get("mask", POSITION_ONLY), round(lat * 1e7), round(lon * 1e7), alt,
                0, 0, 0, 0, 0, 0, 0, 0,
            )
        last_sent.value = time.monotonic()  # CLOCK_MONOTONIC: the same clock in every process
        first.set()
        if stop.wait(PERIOD_S):
            break
    conn.close()


class SetpointStream:
    """Streams to the mock's UDP port ``port``; one child process per :meth:`start`."""

    def __init__(self, port: int) -> None:
        self._port = port
        self._ctx = multiprocessing.get_context("spawn")
        self._stop = self._ctx.Event()
        self._last_sent = self._ctx.Value("d", float("nan"))
        self._proc: Any = None

    def start(self, kind: str = "local", **fields: Any) -> None:
        """Start streaming ``fields``; returns once the first setpoint is sent."""
        self.stop()
        self._stop.clear()
        first = self._ctx.Event()
        self._proc = self._ctx.Process(
            target=_stream, args=(self._port, {"kind": kind, **fields}, self._stop, first,
                                  self._last_sent),
            daemon=True,
        )
        self._proc.start()
        if not first.wait(START_TIMEOUT_S):
            raise RuntimeError(f"the setpoint stream sent nothing in {START_TIMEOUT_S} s")

    def stop(self) -> float:
        """Stop streaming; the time of the last setpoint sent (monotonic), NaN if none."""
        self._stop.set()
        if self._proc is not None:
            self._proc.join(timeout=5)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()
            self._proc = None
        return float(self._last_sent.value)
