"""Carrying out a safety reaction: tell the vehicle first, confirm from telemetry, never wait on
anything else before the vehicle has its next state.

The order (``execute_reaction``): the command to hold, return or land is sent first; if its
acknowledgement is lost or it reports a failure, telemetry decides: the vehicle seen in the
commanded mode within ``CONFIRM_S`` means the command took (PX4 acted and only the ACK was
lost), and the reaction is never downgraded while telemetry shows it working. Only a command
that did not take is followed by a landing where the vehicle is. Then the planner worker is
ended (``before_landing``, with its own deadline), and only then does the flight wait for the
landing. RELEASE sends nothing: someone else has control.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from typing import TYPE_CHECKING, Any, TypeVar

from companion.config import EndAction
from companion.errors import VehicleError
from companion.safety import Reaction

if TYPE_CHECKING:
    from collections.abc import Awaitable, Callable, Coroutine

    from companion.config import MissionSection
    from companion.geofence import Geofence
    from companion.interfaces import Autopilot
    from companion.safety import SafetyConfig
    from companion.streamer import SetpointStreamer
    from mission.trajectory import Trajectory

__all__ = ["CONFIRM_S", "MODE_OF", "WORKER_CLOSE_S", "SurveyEnded", "check_budget_and_pause",
           "check_setpoint_errors",
           "end_reaction", "execute_reaction", "refuse_invalid_plan", "taken_over",
           "unless_aborted"]

T = TypeVar("T")

#: How often a step before the survey looks whether someone else took the vehicle over.
WATCH_S = 0.1

#: How long telemetry may take to show the commanded mode when the command's answer was lost.
CONFIRM_S = 2.0
#: The planner worker is given this long to end once the vehicle has its next state.
WORKER_CLOSE_S = 2.0
#: The flight mode (as MAVSDK names it) that shows each reaction working.
MODE_OF = {Reaction.HOLD: "HOLD", Reaction.RETURN: "RETURN_TO_LAUNCH", Reaction.LAND: "LAND"}


class SurveyEnded(Exception):  # noqa: N818 - a signal that ends the task group, not an error
    """Raised inside the survey's task group to end it, with why and what to do next."""

    def __init__(self, reason: str, reaction: Reaction) -> None:
        super().__init__(reason)
        self.reason = reason
        self.reaction = reaction


def refuse_invalid_plan(fence: Geofence, trajectory: Trajectory, safety: SafetyConfig) -> None:
    """Raise ``SurveyEnded`` (``safety.invalid_plan_reaction``) unless every sample of
    ``trajectory`` is finite and inside ``fence``: a bad plan is never handed to the streamer."""
    problem = fence.trajectory_problem(trajectory)
    if problem is not None:
        raise SurveyEnded(f"invalid_plan: the planned trajectory is not flown: {problem}",
                          safety.invalid_plan_reaction)


def check_budget_and_pause(mission: MissionSection, elapsed_s: float, budget_s: float,
                           paused_for_s: float | None) -> None:
    """Raise ``SurveyEnded`` with the end action once the budget is spent, or a pause has lasted
    longer than ``mission.max_pause_s``."""
    if elapsed_s >= budget_s:
        raise SurveyEnded("budget spent", end_reaction(mission.end_action))
    limit = mission.max_pause_s
    if paused_for_s is not None and paused_for_s > limit:
        raise SurveyEnded(f"paused longer than mission.max_pause_s = {limit:g} s",
                          end_reaction(mission.end_action))


def check_setpoint_errors(streamer: SetpointStreamer, safety: SafetyConfig) -> None:
    """Raise ``SurveyEnded`` once ``safety.setpoint_error_limit`` setpoints in a row could not be
    made or sent: repeated streamer errors are a fault, not a counter."""
    errors = streamer.errors_in_row
    if errors >= safety.setpoint_error_limit:
        raise SurveyEnded(f"setpoint_fault: {errors} setpoints in a row not sent "
                          f"(last: {streamer.last_error})", safety.invalid_plan_reaction)


def taken_over(autopilot: Autopilot, modes: frozenset[str]) -> Callable[[], SurveyEnded | None]:
    """A ``watch`` for :func:`unless_aborted`: RELEASE once the flight mode is neither one of
    ``modes`` nor the one the step started in, or the vehicle armed at the start is disarmed
    (the pilot, or the autopilot's failsafe, has the vehicle: the companion must not fight it)."""
    start = autopilot.status()
    allowed = modes | {start.flight_mode}

    def watch() -> SurveyEnded | None:
        status = autopilot.status()
        if start.armed and not status.armed:
            return SurveyEnded("disarmed: the vehicle was disarmed before the survey began",
                               Reaction.RELEASE)
        if status.flight_mode not in allowed:
            return SurveyEnded(f"mode_changed: flight mode is {status.flight_mode}: someone else "
                               "has control; the companion hands it back", Reaction.RELEASE)
        return None

    return watch


def end_reaction(action: EndAction) -> Reaction:
    """The reaction of a survey that ran to its end: ``[mission] end_action``."""
    return Reaction.LAND if action is EndAction.LAND else Reaction.RETURN


async def _seen_in(autopilot: Autopilot, mode: str, within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while True:
        if autopilot.status().flight_mode == mode:
            return True
        if time.monotonic() >= deadline:
            return False
        await asyncio.sleep(0.05)


async def execute_reaction(
    autopilot: Autopilot,
    reaction: Reaction,
    event: Callable[..., Any],
    *,
    land_timeout_s: float,
    before_landing: Callable[[], Awaitable[None]] | None = None,
) -> None:
    """Carry out ``reaction`` (see the module docstring); ``event(kind, **fields)`` records
    each step."""
    if reaction is Reaction.RELEASE:
        event("control_released")
        if before_landing is not None:
            await before_landing()
        return
    actions = {Reaction.HOLD: autopilot.hold, Reaction.RETURN: autopilot.return_to_launch,
               Reaction.LAND: autopilot.land}
    try:
        await actions[reaction]()
    except VehicleError as exc:
        if await _seen_in(autopilot, MODE_OF[reaction], CONFIRM_S):
            event("reaction_confirmed", reaction=reaction.value, by="telemetry",
                  error=str(exc))
        else:
            event("reaction_failed", reaction=reaction.value, error=str(exc))
            if reaction is not Reaction.LAND:
                try:
                    await autopilot.land()
                    event("landing_instead")
                except VehicleError as land_exc:
                    if await _seen_in(autopilot, "LAND", CONFIRM_S):
                        event("landing_instead", by="telemetry")
                    else:
                        event("reaction_failed", reaction="land", error=str(land_exc))
    if before_landing is not None:
        await before_landing()
    if reaction in (Reaction.RETURN, Reaction.LAND):
        try:
            await autopilot.wait_landed(land_timeout_s)
            event("landed")
        except VehicleError as exc:
            event("landing_not_confirmed", error=str(exc))


async def unless_aborted(
    step: Coroutine[Any, Any, T],
    phase: str,
    controls: asyncio.Queue[tuple[str, str]],
    autopilot: Autopilot,
    end_action: EndAction,
    event: Callable[..., Any],
    watch: Callable[[], SurveyEnded | None] | None = None,
) -> T:
    """Run one step before the survey's tasks (arm, take-off, first plan, offboard start) while
    watching ``controls``: an abort cancels the step at once and raises ``SurveyEnded`` with the
    reaction (the end action in the air, land an armed vehicle on the ground, else release).
    Pause and resume are put back for the survey. ``watch``, polled every 0.1 s, returns the
    ``SurveyEnded`` of a vehicle that someone else has taken over (the pilot's mode change), which
    cancels the step and is raised."""
    task = asyncio.ensure_future(step)
    held: list[tuple[str, str]] = []
    try:
        while True:
            getter = asyncio.ensure_future(controls.get())
            done, _ = await asyncio.wait({task, getter}, return_when=asyncio.FIRST_COMPLETED,
                                         timeout=None if watch is None else WATCH_S)
            ended = None if watch is None or task in done else watch()
            if ended is not None:
                getter.cancel()
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
                event("taken_over_before_survey", phase=phase, reason=ended.reason)
                raise ended
            if getter in done:
                kind, reason = getter.result()
                if kind == "abort":
                    task.cancel()
                    with contextlib.suppress(asyncio.CancelledError, Exception):
                        await task
                    status = autopilot.status()
                    reaction = (end_reaction(end_action) if status.in_air
                                else Reaction.LAND if status.armed else Reaction.RELEASE)
                    event("aborted_before_survey", phase=phase, reason=reason)
                    raise SurveyEnded(f"aborted: {reason} (during {phase})", reaction)
                held.append((kind, reason))
            else:
                getter.cancel()
            if task in done:
                return task.result()
    finally:
        for control in held:
            controls.put_nowait(control)
