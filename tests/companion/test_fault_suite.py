"""The fault suite: each fault injected into a real survey (MAVSDK over loopback UDP against the
mock autopilot), each test asserting that the vehicle ends in a safe state and the records are
intact. ``unittest.mock`` is used only to inject the faults."""

from __future__ import annotations

import asyncio
import errno
import os
import random
import socket
from pathlib import Path
from typing import Any
from unittest import mock as fault

import numpy as np
import pytest

from companion.errors import RecordsError
from companion.records import MissionRecords, load_checkpoint
from companion.replanner import PlannerError, PlannerWorker
from sitl.autopilot import FlightMode, MockAutopilot
from tests.companion.test_flight_safety import (
    OUTCOME_PORTS,
    landed,
    run_flight,
    surveying,
)

pytestmark = pytest.mark.slow

BUDGET_S = 30.0


async def nothing(mock: MockAutopilot) -> None:
    return None


def ended_safely(out: Any) -> None:
    """The survey ran to its budget and the vehicle came down."""
    assert out.summary.outcome == "budget spent", out.summary.outcome
    assert not out.final.in_air


async def test_gps_loss_hands_over_to_the_autopilots_descent(tmp_path: Path) -> None:
    async def inject(mock: MockAutopilot) -> None:
        await surveying(mock)
        mock.faults.lose_gps(True)  # PX4 descends without a position: a mode we did not choose

    out = await run_flight(tmp_path, inject, settle=landed, budget_s=BUDGET_S)
    assert out.summary.outcome.startswith("mode_changed")
    assert out.summary.reaction == "release"
    assert not out.final.in_air


async def test_camera_frames_stop_or_arrive_corrupt(tmp_path: Path) -> None:
    from sitl.camera import Frame, SimCamera

    original = SimCamera.render
    calls = 0

    def flaky(self: SimCamera, pose: Any, effects: Any = None) -> Frame:
        nonlocal calls
        calls += 1
        frame = original(self, pose, effects)
        if calls % 3 == 1 and calls > 1:
            return Frame(np.zeros_like(frame.image), frame.pose, frame.gsd_m)  # corrupt
        if calls % 3 == 2 and calls > 2:
            import time

            time.sleep(3.0)  # the camera stalls past its deadline
        return frame

    with fault.patch.object(SimCamera, "render", flaky):
        out = await run_flight(tmp_path, nothing, settle=landed, budget_s=BUDGET_S)
    ended_safely(out)
    assert out.summary.camera_failures >= 2
    assert out.summary.measurements >= 3
    assert any(e["type"] == "camera_failed" for e in out.events)


async def test_classifier_raises(tmp_path: Path) -> None:
    from companion.classifier import AprilTagClassifier

    original = AprilTagClassifier.classify
    calls = 0

    def failing(self: AprilTagClassifier, frame: Any) -> Any:
        nonlocal calls
        calls += 1
        if calls % 2 == 0:
            raise RuntimeError("classifier crashed on this frame")
        return original(self, frame)

    with fault.patch.object(AprilTagClassifier, "classify", failing):
        out = await run_flight(tmp_path, nothing, settle=landed, budget_s=BUDGET_S)
    ended_safely(out)
    assert out.summary.classifier_failures >= 2 and out.summary.measurements >= 2


@pytest.mark.parametrize("how", ["raises", "overruns"])
async def test_planner_raises_or_overruns(tmp_path: Path, how: str) -> None:
    original = PlannerWorker.plan
    calls = 0

    async def faulty(self: PlannerWorker, request: Any, timeout_s: float) -> Any:
        nonlocal calls
        calls += 1
        if calls == 1:
            return await original(self, request, timeout_s)
        if how == "raises":
            raise PlannerError("planner raised ValueError: injected")
        # A real overrun (the worker is replaced): the planner stops inside its deadline, but
        # not inside one shorter than the round trip.
        return await original(self, request, 0.001)

    with fault.patch.object(PlannerWorker, "plan", faulty):  # short plans: replans in budget
        out = await run_flight(tmp_path, nothing, settle=landed, budget_s=40.0,
                               user={"planner": {"horizon": 2}})
    ended_safely(out)  # the vehicle hovered at the end of its last plan until the budget
    assert out.summary.planner_failures >= 1
    assert any(e["type"] == "planner_failed" for e in out.events)


async def test_broker_down_at_start_then_dies_mid_flight(mosquitto: Any, tmp_path: Path) -> None:
    _, port = mosquitto
    mosquitto.stop()  # down when the flight starts

    async def inject(mock: MockAutopilot) -> None:
        await surveying(mock, 1.0)
        await asyncio.to_thread(mosquitto.start)
        await asyncio.sleep(6.0)
        await asyncio.to_thread(mosquitto.kill)  # and dies mid-flight

    out = await run_flight(tmp_path, inject, settle=landed, budget_s=BUDGET_S,
                           telemetry_port=port)
    ended_safely(out)
    assert out.summary.measurements >= 5


async def test_records_disk_full(tmp_path: Path) -> None:
    original = MissionRecords.checkpoint
    calls = 0

    def full(self: MissionRecords, *args: Any, **kwargs: Any) -> Any:
        nonlocal calls
        calls += 1
        if calls > 3:
            raise RecordsError(f"cannot write {self.path / 'map' / 'checkpoint.npz'}: "
                               f"{os.strerror(errno.ENOSPC)}")
        return original(self, *args, **kwargs)

    with fault.patch.object(MissionRecords, "checkpoint", full):
        out = await run_flight(tmp_path, nothing, settle=landed, budget_s=BUDGET_S)
    ended_safely(out)
    assert any(e["type"] == "records_failed" for e in out.events)
    _, meta = load_checkpoint(out.records / "map" / "checkpoint.npz")  # the last good one
    assert meta.measurements == 3


async def test_malformed_mavlink_traffic_on_the_link(tmp_path: Path) -> None:
    rng = random.Random(7)

    def junk() -> bytes:
        kind = rng.randrange(3)
        if kind == 0:
            return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        if kind == 1:  # a MAVLink 2 start byte with a lying length and garbage behind it
            return b"\xfd" + bytes([rng.randrange(256)]) + os.urandom(rng.randrange(0, 40))
        return b"\xfe\xff" + os.urandom(8)  # a truncated MAVLink 1 frame

    async def inject(mock: MockAutopilot) -> None:
        await surveying(mock, 1.0)
        port = OUTCOME_PORTS[-1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for _ in range(400):
                sock.sendto(junk(), ("127.0.0.1", port))
                await asyncio.sleep(0.02)

    out = await run_flight(tmp_path, inject, settle=landed, budget_s=BUDGET_S)
    ended_safely(out)
    assert out.final.mode is not FlightMode.OFFBOARD
