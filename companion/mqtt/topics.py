"""Topic names of the telemetry, their quality of service and retain flags, and topic checks.

Topics are relative (``"state"``, ``"map/png"``); a sink puts them under
``{prefix}/{vehicle_id}/``. The schemas of their payloads are in ``docs/telemetry.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

if TYPE_CHECKING:
    from collections.abc import Mapping

__all__ = [
    "RETAINED_TOPICS",
    "TOPICS",
    "TOPIC_DETECTIONS",
    "TOPIC_EVENTS",
    "TOPIC_MAP_PNG",
    "TOPIC_PLAN",
    "TOPIC_PROGRESS",
    "TOPIC_STATE",
    "TOPIC_STATUS",
    "TopicSpec",
    "check_relative_topic",
    "topic_spec",
]

TOPIC_STATE: Final = "state"
TOPIC_PROGRESS: Final = "progress"
TOPIC_DETECTIONS: Final = "detections"
TOPIC_PLAN: Final = "plan"
TOPIC_MAP_PNG: Final = "map/png"
TOPIC_EVENTS: Final = "events"
TOPIC_STATUS: Final = "status"


@dataclass(frozen=True, slots=True)
class TopicSpec:
    """How a topic is sent: MQTT quality of service and whether the broker retains it."""

    qos: int
    retained: bool


#: The documented topics. High-rate topics go at QoS 0 (a lost state message is replaced by the
#: next one); events and the status at QoS 1. Retained topics are what a ground station joining
#: late needs at once: the status, the current plan and the latest map image.
TOPICS: Final[Mapping[str, TopicSpec]] = {
    TOPIC_STATE: TopicSpec(qos=0, retained=False),
    TOPIC_PROGRESS: TopicSpec(qos=0, retained=False),
    TOPIC_DETECTIONS: TopicSpec(qos=0, retained=False),
    TOPIC_PLAN: TopicSpec(qos=0, retained=True),
    TOPIC_MAP_PNG: TopicSpec(qos=0, retained=True),
    TOPIC_EVENTS: TopicSpec(qos=1, retained=False),
    TOPIC_STATUS: TopicSpec(qos=1, retained=True),
}
RETAINED_TOPICS: Final = frozenset(t for t, spec in TOPICS.items() if spec.retained)
_DEFAULT_SPEC: Final = TopicSpec(qos=0, retained=False)


def is_topic_name(topic: object) -> bool:
    """Whether ``topic`` is an MQTT topic name: non-empty levels, no wildcard, no NUL."""
    return (
        isinstance(topic, str)
        and bool(topic)
        and not topic.startswith("/")
        and not topic.endswith("/")
        and "//" not in topic
        and not any(c in topic for c in "+#\x00")
    )


def check_relative_topic(topic: str) -> None:
    """Raise ``ValueError`` unless ``topic`` is a relative topic name (no wildcards)."""
    if not is_topic_name(topic):
        raise ValueError(
            f"telemetry topic must be relative, non-empty, without '+' or '#', got {topic!r}"
        )



def topic_spec(topic: str, retain: bool, qos: int | None) -> TopicSpec:
    """How to send a message on ``topic``: its documented QoS unless ``qos`` is given, retained
    if the topic is or ``retain`` asks; ``ValueError`` for a QoS other than 0, 1 or 2."""
    base = TOPICS.get(topic, _DEFAULT_SPEC)
    chosen = base.qos if qos is None else qos
    if chosen not in (0, 1, 2):
        raise ValueError(f"MQTT QoS must be 0, 1 or 2, got {qos!r}")
    return TopicSpec(qos=chosen, retained=retain or base.retained)

