"""Each safety reaction of the flight, triggered by the mock autopilot's fault injection while a
real survey is flying (real MAVSDK over loopback UDP, the companion's flight as ``weedscout fly``
runs it). Each test checks what the vehicle ends up doing and that the records are complete."""

from __future__ import annotations

import asyncio
import json
import os
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from cli.fly import sim_renderer, sitl_config
from companion.app import fly
from companion.records import read_events
from mission.frames import NED, geodetic_to_ned, ned_to_geodetic
from sitl.autopilot import (
    DEFAULT_HOME,
    AutopilotConfig,
    AutopilotState,
    FlightMode,
    LinkConfig,
    MockAutopilot,
    free_udp_port,
)
from sitl.field import seeded_field
from tests.companion.conftest import free_tcp_port
from tests.fast_telemetry import FAST_RATES_HZ

pytestmark = pytest.mark.slow

PARAMS = {"COM_OF_LOSS_T": 1.0, "RTL_RETURN_ALT": 10.0, "RTL_DESCEND_ALT": 8.0,
          "MPC_LAND_SPEED": 2.0, "MPC_TKO_SPEED": 2.5, "COM_FAIL_ACT_T": 1.0}


#: The UDP port MAVSDK listens on in the latest flight (for tests that send it traffic).
OUTCOME_PORTS: list[int] = []


@dataclass
class Outcome:
    summary: Any
    records: Path
    final: AutopilotState
    events: list[dict[str, Any]]


async def wait_for(mock: MockAutopilot, predicate: Callable[[AutopilotState], bool],
                   timeout_s: float, what: str) -> AutopilotState:
    deadline = time.monotonic() + timeout_s
    while True:
        state = mock.state()
        if predicate(state):
            return state
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not reached in {timeout_s} s; last state: {state}")
        await asyncio.sleep(0.1)


async def surveying(mock: MockAutopilot, seconds: float = 3.0) -> None:
    """Until the survey has been flying offboard for ``seconds``."""
    await wait_for(mock, lambda s: s.mode is FlightMode.OFFBOARD, 60.0, "offboard")
    await asyncio.sleep(seconds)


async def run_flight(
    tmp_path: Path,
    inject: Callable[[MockAutopilot], Awaitable[None]],
    *,
    user: dict[str, Any] | None = None,
    gcs_port: int | None = None,
    settle: Callable[[AutopilotState], bool] | None = None,
    budget_s: float = 90.0,
    telemetry_port: int | None = None,
) -> Outcome:
    port = free_udp_port()
    links = [LinkConfig.with_rates("api", f"udpout:127.0.0.1:{port}", **FAST_RATES_HZ)]
    if gcs_port is not None:
        links.append(LinkConfig.with_rates("gcs", f"udpout:127.0.0.1:{gcs_port}", **FAST_RATES_HZ))
    mock = MockAutopilot(AutopilotConfig(home=DEFAULT_HOME, links=tuple(links), params=PARAMS))
    data = {"telemetry": {"port": telemetry_port or free_tcp_port()},
            "mission": {"takeoff_altitude_m": 6.0}, **(user or {})}
    config = sitl_config(DEFAULT_HOME, data, budget_s=budget_s,
                         records=str(tmp_path / "records"))
    with mock:
        OUTCOME_PORTS.append(port)
        world = seeded_field(config.planning.field, 0, 30)
        flight = asyncio.create_task(fly(config, f"udpin://127.0.0.1:{port}",
                                         renderer=sim_renderer(config, world),
                                         truth=world.truth_grid()))
        injector = asyncio.create_task(inject(mock))
        async with asyncio.timeout(240):
            summary, records = await flight
        injector.cancel()
        final = mock.state()
        if settle is not None:
            final = await wait_for(mock, settle, 90.0, "the vehicle's final state")
    summary_file = json.loads((records / "summary.json").read_text())
    assert summary_file["status"] == "completed", summary_file
    events = read_events(records / "events.jsonl")
    assert events[-1]["type"] == "flight_finished"
    return Outcome(summary, records, final, events)


def landed(state: AutopilotState) -> bool:
    return not state.in_air


def horizontal_distance_from_home_m(state: AutopilotState) -> float:
    ned = geodetic_to_ned(state.position, DEFAULT_HOME)
    return float((ned.north_m ** 2 + ned.east_m ** 2) ** 0.5)


async def test_low_battery_returns_home_and_lands(tmp_path: Path) -> None:
    async def inject(mock: MockAutopilot) -> None:
        await surveying(mock)
        mock.faults.set_battery_remaining(0.20)  # below the app's 25%, above PX4's own 15%

    out = await run_flight(tmp_path, inject, settle=landed)
    assert out.summary.outcome.startswith("battery_low")
    assert out.summary.reaction == "return"
    assert horizontal_distance_from_home_m(out.final) < 2.0


async def test_critical_battery_lands_where_it_is(tmp_path: Path) -> None:
    async def inject(mock: MockAutopilot) -> None:
        await surveying(mock, 8.0)
        mock.faults.set_battery_remaining(0.10)  # below the app's 12%, above PX4's 7%

    out = await run_flight(tmp_path, inject, settle=landed)
    assert out.summary.outcome.startswith("battery_critical")
    assert out.summary.reaction == "land"
    assert any(e["type"] == "landed" for e in out.events)


async def test_pilot_taking_control_is_never_fought(tmp_path: Path) -> None:
    gcs_port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)

    async def inject(mock: MockAutopilot) -> None:
        await surveying(mock)
        # The pilot (a ground station) switches to Hold: DO_SET_MODE, PX4 custom mode AUTO/LOITER.
        await asyncio.to_thread(gcs.wait_heartbeat, timeout=5)
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                                  129, 4, 3, 0, 0, 0, 0)

    try:
        out = await run_flight(tmp_path, inject, gcs_port=gcs_port)
    finally:
        gcs.close()
    assert out.summary.outcome.startswith("mode_changed")
    assert out.summary.reaction == "release"
    # The app sent nothing after the pilot's switch: the vehicle is still holding in the air.
    assert out.final.mode is FlightMode.HOLD and out.final.in_air and out.final.armed
    assert any(e["type"] == "control_released" for e in out.events)


async def test_link_loss_ends_the_survey_and_the_vehicle_comes_down(tmp_path: Path) -> None:
    async def inject(mock: MockAutopilot) -> None:
        await surveying(mock)
        mock.faults.lose_link(6.0)

    out = await run_flight(tmp_path, inject, settle=landed)
    assert out.summary.outcome.startswith("link_lost")
    assert out.summary.reaction == "return"
    assert out.final.mode is not FlightMode.OFFBOARD


async def test_outside_the_fence_holds(tmp_path: Path) -> None:
    # The field starts 20 m east of home: the vehicle takes off outside the fence (margin 2 m).
    corner = ned_to_geodetic(NED(-15.0, 20.0, 0.0), DEFAULT_HOME)
    user = {"field": {"origin_lat_deg": corner.lat_deg, "origin_lon_deg": corner.lon_deg,
                      "ground_alt_amsl_m": DEFAULT_HOME.alt_amsl_m},
            "safety": {"fence_margin_m": 2.0, "fence_breach_tolerance_m": 2.0}}

    async def inject(mock: MockAutopilot) -> None:
        return None

    out = await run_flight(tmp_path, inject, user=user)
    assert out.summary.outcome.startswith("fence_breach")
    assert out.summary.reaction == "hold"
    assert out.final.mode is FlightMode.HOLD and out.final.in_air


async def test_offboard_refused_returns_home(tmp_path: Path) -> None:
    async def inject(mock: MockAutopilot) -> None:
        mock.faults.refuse_offboard(True)

    out = await run_flight(tmp_path, inject, settle=landed)
    assert out.summary.outcome.startswith("error: VehicleError")
    assert out.summary.reaction == "return"
    assert horizontal_distance_from_home_m(out.final) < 2.0


async def test_a_late_plan_is_dropped_the_vehicle_hovers_and_resumes(tmp_path: Path) -> None:
    from unittest import mock as fault

    from companion.replanner import PlannerWorker

    original = PlannerWorker.plan
    calls = 0

    async def slow_second_plan(self: PlannerWorker, request: Any, timeout_s: float) -> Any:
        nonlocal calls
        calls += 1
        result = await original(self, request, timeout_s)
        if calls == 2:  # the first replan in flight arrives long after its hand-over
            await asyncio.sleep(25.0)
        return result

    async def inject(mock: MockAutopilot) -> None:
        return None

    with fault.patch.object(PlannerWorker, "plan", slow_second_plan):
        out = await run_flight(tmp_path, inject, user={"planner": {"horizon": 3}},
                               settle=landed)
    kinds = [e["type"] for e in out.events]
    assert "plan_late" in kinds
    late = kinds.index("plan_late")
    assert "handover" in kinds[late:]  # a later plan took over: the survey resumed
    assert out.summary.late_plans >= 1
    assert out.summary.outcome == "budget spent"  # no failsafe: the vehicle hovered, in offboard
