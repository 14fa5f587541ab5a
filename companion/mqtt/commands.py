"""The command channel: start, abort, pause and resume sent to the vehicle over MQTT.

A ground station publishes a JSON command on ``{prefix}/{vehicle_id}/command``::

    {"command": "start", "id": "5f0c...", "reason": "field 3, wind 4 m/s"}

- :class:`Command` is a validated command (frozen); :func:`parse_command` makes one from a
  payload's bytes or raises :class:`CommandError` with a message that says what is wrong.
- :class:`MqttCommandListener` subscribes to the command topic with the vehicle's credentials
  (the same :class:`~companion.mqtt.TelemetryConfig` as the telemetry sink), reconnects
  forever while the broker is down, and puts every valid command on a bounded ``asyncio.Queue``
  for the service to act on. Every message that arrives is acknowledged on
  ``{prefix}/{vehicle_id}/command/ack`` with ``{"id", "accepted", "error", ...}``: a malformed or
  refused command gets ``accepted: false`` and the reason, and never raises into the caller.

Who may send a command is decided by the broker, not here: the documented mosquitto configuration
(``deploy/mosquitto/``) lets only authenticated clients with write access to the command topic (the
operator) publish there, over TLS. The listener accepts what reaches it on that topic, so the
security argument is the broker's ACL, and the tests check it against a real mosquitto.

The payload and acknowledgement schemas are in ``docs/telemetry.md`` ("Commands").
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import secrets
import ssl
import uuid
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Final, Literal, Self, cast, get_args

import aiomqtt

from companion.errors import CompanionError
from companion.mqtt.telemetry import (
    TelemetryConfig,
    _abandon_connect,  # the same half-open-socket clean-up as the telemetry sink
    encode_json,
    mqtt_password,
    tls_context,
    utc_iso,
)

__all__ = [
    "COMMANDS",
    "MAX_ID_CHARS",
    "MAX_PAYLOAD_BYTES",
    "MAX_REASON_CHARS",
    "TOPIC_COMMAND",
    "TOPIC_COMMAND_ACK",
    "Command",
    "CommandCheck",
    "CommandError",
    "CommandName",
    "MqttCommandListener",
    "ack_payload",
    "parse_command",
]

_log = logging.getLogger(__name__)
_mqtt_log = logging.getLogger(__name__ + ".mqtt")

CommandName = Literal["start", "abort", "pause", "resume"]
#: The commands, in the order the documentation lists them.
COMMANDS: Final[tuple[CommandName, ...]] = get_args(CommandName)

TOPIC_COMMAND: Final = "command"
TOPIC_COMMAND_ACK: Final = "command/ack"

MAX_PAYLOAD_BYTES: Final = 4096
MAX_ID_CHARS: Final = 64
MAX_REASON_CHARS: Final = 256
_KEYS: Final = ("command", "id", "reason")
_REQUIRED: Final = ("command", "id")
_SHOWN_CHARS: Final = 40  # of an offending value in an error message


class CommandError(CompanionError, ValueError):
    """A command payload is malformed; the message says why.

    ``command_id`` is the payload's ``id`` when one could be read (so that the refusal can be
    acknowledged under it), else ``None``.
    """

    def __init__(self, message: str, *, command_id: str | None = None) -> None:
        super().__init__(message)
        self.command_id = command_id


@dataclass(frozen=True, slots=True)
class Command:
    """A valid command: what to do, the sender's id for it, and an optional reason.

    ``id`` is chosen by the sender, 1 to :data:`MAX_ID_CHARS` printable characters, and should be
    unique (a UUID): the listener treats a repeated id as a redelivery of the same command.
    Construction validates like :func:`parse_command` and raises :class:`CommandError`.
    """

    command: CommandName
    id: str
    reason: str | None = None

    def __post_init__(self) -> None:
        _check_command(self.command)
        _check_id(self.id)
        _check_reason(self.reason, self.id)

    @classmethod
    def new(cls, command: CommandName, *, reason: str | None = None) -> Command:
        """A command with a fresh random id (for a sender: the ground station, a CLI)."""
        return cls(command, uuid.uuid4().hex, reason)

    def to_dict(self) -> dict[str, str]:
        """The JSON object of this command (``reason`` left out when there is none)."""
        out = {"command": self.command, "id": self.id}
        if self.reason is not None:
            out["reason"] = self.reason
        return out

    def to_json(self) -> bytes:
        """The payload to publish on the command topic; ``parse_command`` reads it back."""
        return encode_json(self.to_dict())


def parse_command(payload: bytes) -> Command:
    """The :class:`Command` in ``payload`` (UTF-8 JSON), or :class:`CommandError` saying what is
    wrong: not bytes, empty, too long, not UTF-8, not JSON, not an object, a duplicate, missing
    or unknown key, an unknown command, a value of the wrong type, too long or not printable.

    Never raises anything else.
    """
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise CommandError(f"a command payload must be bytes, got {type(payload).__name__}")
    data = bytes(payload)
    if not data:
        raise CommandError(
            "empty payload: not a command (an empty message is how a retained one is cleared)"
        )
    if len(data) > MAX_PAYLOAD_BYTES:
        raise CommandError(
            f"command payload is {len(data)} bytes, more than the {MAX_PAYLOAD_BYTES} allowed"
        )
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CommandError(f"command payload is not UTF-8 text: {exc}") from None
    try:
        value = json.loads(text, object_pairs_hook=_unique_keys, parse_constant=_no_constant)
    except CommandError:
        raise
    except json.JSONDecodeError as exc:
        raise CommandError(f"command payload is not JSON: {exc}") from None
    except RecursionError:
        raise CommandError("command payload is not a command: JSON nested too deeply") from None
    except ValueError as exc:  # e.g. an integer with too many digits
        raise CommandError(f"command payload is not usable JSON: {exc}") from None
    if not isinstance(value, dict):
        raise CommandError(f"a command must be a JSON object, got {_json_type(value)}")
    return _command_from_object(value)


def _command_from_object(obj: dict[str, Any]) -> Command:
    raw_id = obj.get("id")
    command_id = raw_id if _valid_id(raw_id) else None
    unknown = [key for key in obj if key not in _KEYS]
    if unknown:
        raise CommandError(
            f"unknown key {_shown(unknown[0])} in the command; allowed: {', '.join(_KEYS)}",
            command_id=command_id,
        )
    for key in _REQUIRED:
        if key not in obj:
            raise CommandError(f"the command has no {key!r}", command_id=command_id)
    try:
        return Command(obj["command"], obj["id"], obj.get("reason"))
    except CommandError as exc:
        raise CommandError(str(exc), command_id=command_id) from None


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise CommandError(f"key {_shown(key)} appears twice in the command")
        out[key] = value
    return out


def _no_constant(name: str) -> Any:
    raise CommandError(f"command payload is not strict JSON: {name} is not a JSON value")


def _json_type(value: object) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "an object"
    return f"a {type(value).__name__}"


def _shown(value: object) -> str:
    """``repr(value)``, cut to a length that keeps a log line readable."""
    text = repr(value)
    if len(text) > _SHOWN_CHARS:
        text = text[: _SHOWN_CHARS - 3] + "..."
    return text


def _check_command(value: object) -> None:
    if not isinstance(value, str):
        raise CommandError(f"'command' must be a string, got {_json_type(value)}")
    if value not in COMMANDS:
        raise CommandError(
            f"unknown command {_shown(value)}; expected one of {', '.join(COMMANDS)}"
        )


def _valid_id(value: object) -> bool:
    return (
        isinstance(value, str)
        and 0 < len(value) <= MAX_ID_CHARS
        and value.isprintable()
        and not value.isspace()
    )


def _check_id(value: object) -> None:
    if not isinstance(value, str):
        raise CommandError(f"'id' must be a string, got {_json_type(value)}")
    if not value or value.isspace():
        raise CommandError("'id' must not be empty or blank")
    if len(value) > MAX_ID_CHARS:
        raise CommandError(
            f"'id' is {len(value)} characters long, more than the {MAX_ID_CHARS} allowed"
        )
    if not value.isprintable():
        raise CommandError(f"'id' must be printable text, got {_shown(value)}")


def _check_reason(value: object, command_id: str) -> None:
    if value is None:
        return
    if not isinstance(value, str):
        raise CommandError(
            f"'reason' must be a string or null, got {_json_type(value)}", command_id=command_id
        )
    if len(value) > MAX_REASON_CHARS:
        raise CommandError(
            f"'reason' is {len(value)} characters long, more than the {MAX_REASON_CHARS} allowed",
            command_id=command_id,
        )
    if not value.isprintable():
        raise CommandError(
            f"'reason' must be printable text on one line, got {_shown(value)}",
            command_id=command_id,
        )


def ack_payload(
    command_id: str | None,
    *,
    accepted: bool,
    error: str | None = None,
    command: CommandName | None = None,
    duplicate: bool = False,
) -> dict[str, Any]:
    """Topic ``command/ack``: the verdict on one command message (``docs/telemetry.md``)."""
    return {
        "id": command_id,
        "accepted": accepted,
        "error": error,
        "command": command,
        "duplicate": duplicate,
        "time_utc": utc_iso(),
    }


#: A last check before a command is queued: ``None`` to accept it, or the reason to refuse it
#: (sent in the acknowledgement). Called in the event loop; it must not block.
CommandCheck = Callable[[Command], str | None]


class _SubscriptionRefusedError(Exception):
    """The broker answered the SUBSCRIBE with a failure code."""


class MqttCommandListener:
    """Receives commands on ``{prefix}/{vehicle_id}/command`` and queues the valid ones.

    ``async with MqttCommandListener(config) as listener:`` starts a background task
    (``commands-mqtt``) that connects with ``config``'s user name, password (or password file)
    and TLS CA, subscribes to ``topic`` (default the vehicle's command topic) at QoS 1, and on any
    failure (refused, TLS, the broker dying) waits ``reconnect_interval_s`` and connects again,
    forever. Each connection is a clean session: commands sent while the vehicle is not connected
    are not queued by the broker and never arrive late.

    Every message on the topic is answered on ``{topic}/ack`` (:func:`ack_payload`):

    - a valid command is put on :attr:`commands` (an ``asyncio.Queue`` of ``queue_size``) and
      acknowledged ``accepted: true``;
    - a malformed one is acknowledged ``accepted: false`` with :class:`CommandError`'s message;
    - a retained one is refused: a command is acted on when it is sent, not replayed to each new
      subscription;
    - ``check`` (:data:`CommandCheck`) may refuse a valid command with a reason;
    - when the queue is full the command is refused and an error logged: never dropped silently;
    - an id already accepted (QoS 1 may deliver twice) is acknowledged again with
      ``duplicate: true`` and not queued again. The last ``remember_ids`` accepted ids are kept.

    Nothing raises into the caller: take commands with ``await listener.get()``,
    ``listener.commands.get()`` or ``async for command in listener``. ``stats()`` counts what
    happened. Leaving the context disconnects; commands still queued stay on :attr:`commands`.
    """

    def __init__(
        self,
        config: TelemetryConfig,
        *,
        topic: str | None = None,
        queue_size: int = 16,
        check: CommandCheck | None = None,
        client_id: str | None = None,
        remember_ids: int = 1024,
        close_timeout_s: float = 2.0,
    ) -> None:
        self.config = config
        self.topic = config.topic(TOPIC_COMMAND) if topic is None else topic
        _check_full_topic(self.topic)
        self.ack_topic = f"{self.topic}/ack"
        if isinstance(queue_size, bool) or not isinstance(queue_size, int) or queue_size < 1:
            raise ValueError(f"queue_size must be a positive integer, got {queue_size!r}")
        if isinstance(remember_ids, bool) or not isinstance(remember_ids, int) or remember_ids < 1:
            raise ValueError(f"remember_ids must be a positive integer, got {remember_ids!r}")
        self.queue_size = queue_size
        self.check = check
        self.remember_ids = remember_ids
        self.close_timeout_s = close_timeout_s
        self.client_id = client_id or (
            f"{config.prefix.replace('/', '-')}-{config.vehicle_id}-commands-"
            f"{secrets.token_hex(4)}"
        )
        self.commands: asyncio.Queue[Command] = asyncio.Queue(maxsize=queue_size)
        self._accepted_ids: OrderedDict[str, CommandName] = OrderedDict()
        self._counts = dict.fromkeys(
            ("received", "accepted", "rejected", "malformed", "duplicates", "acks",
             "ack_failures", "connections", "reconnects", "connect_failures"),
            0,
        )
        self._tls: ssl.SSLContext | None = None
        self._password: str | None = None
        self._task: asyncio.Task[None] | None = None
        self._subscribed = asyncio.Event()
        self._failures_in_a_row = 0
        self._connected = False

    # --- the consumer's side ------------------------------------------------------------------

    async def get(self) -> Command:
        """The next command (waits for one)."""
        return await self.commands.get()

    def __aiter__(self) -> Self:
        return self

    async def __anext__(self) -> Command:
        return await self.commands.get()

    @property
    def subscribed(self) -> bool:
        """Whether the listener is connected and subscribed right now."""
        return self._subscribed.is_set()

    async def wait_subscribed(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until the listener is subscribed; whether it is."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                await self._subscribed.wait()
        return self._subscribed.is_set()

    def stats(self) -> dict[str, int]:
        """Counts: ``received`` (messages), ``accepted`` (queued), ``rejected`` (valid but
        refused: retained, full queue, the check), ``malformed``, ``duplicates``, ``acks``
        (sent), ``ack_failures``, ``connections``, ``reconnects``, ``connect_failures``, and now:
        ``queued`` and ``subscribed`` (0/1)."""
        out = dict(self._counts)
        out["queued"] = self.commands.qsize()
        out["subscribed"] = int(self.subscribed)
        return out

    # --- lifecycle ----------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        if self._task is not None:
            raise RuntimeError("MqttCommandListener can be entered once")
        self._tls = tls_context(self.config)
        self._password = mqtt_password(self.config)
        self._task = asyncio.create_task(self._run(), name="commands-mqtt")
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Disconnect and stop the background task (commands already queued stay queued)."""
        task = self._task
        if task is None or task.done():
            return
        for _ in range(3):  # a cancelled session disconnects politely, which may wait too
            task.cancel()
            await asyncio.wait({task}, timeout=self.close_timeout_s)
            if task.done():
                break
        if not task.done():
            _log.warning("commands: the MQTT task did not stop; leaving it")
        elif not task.cancelled():
            task.exception()  # retrieved: _run never raises, but do not leave it unread

    # --- internals ----------------------------------------------------------------------------

    async def _run(self) -> None:
        while True:
            try:
                await self._session()
            except Exception as exc:  # every failure of a session means: reconnect
                self._session_failed(exc)
            finally:
                self._connected = False
                self._subscribed.clear()
            await asyncio.sleep(self.config.reconnect_interval_s)

    def _session_failed(self, exc: BaseException) -> None:
        while isinstance(exc, BaseExceptionGroup) and len(exc.exceptions) == 1:
            exc = exc.exceptions[0]
        self._failures_in_a_row += 1
        cfg = self.config
        refused = isinstance(exc, aiomqtt.MqttCodeError) and "authori" in str(exc).lower()
        if isinstance(exc, _SubscriptionRefusedError) or refused:
            level = logging.ERROR if self._failures_in_a_row == 1 else logging.DEBUG
        else:
            level = logging.WARNING if self._failures_in_a_row == 1 else logging.DEBUG
        what = "lost the broker" if self._connected else "cannot use the broker"
        _log.log(
            level, "commands: %s at %s:%d as %r (%s); no commands until it works, retrying "
            "every %.1f s", what, cfg.host, cfg.port, cfg.username, exc,
            cfg.reconnect_interval_s,
        )

    def _client(self) -> aiomqtt.Client:
        cfg = self.config
        return aiomqtt.Client(
            cfg.host,
            cfg.port,
            username=cfg.username,
            password=self._password,
            identifier=self.client_id,
            keepalive=cfg.keepalive_s,
            timeout=float(cfg.keepalive_s),
            tls_context=self._tls,
            clean_session=True,
            logger=_mqtt_log,
        )

    async def _session(self) -> None:
        """One connection: subscribe, then handle messages until it drops (raises)."""
        entered = False
        client = self._client()
        try:
            async with client:
                entered = True
                self._connected = True
                self._counts["connections"] += 1
                if self._counts["connections"] > 1:
                    self._counts["reconnects"] += 1
                granted = await client.subscribe(self.topic, qos=1)
                _check_granted(granted, self.topic)
                self._failures_in_a_row = 0
                self._subscribed.set()
                _log.info("commands: listening on %s at %s:%d as %s", self.topic,
                          self.config.host, self.config.port, self.client_id)
                async for message in client.messages:
                    await self._handle(client, message)
        except aiomqtt.MqttError:
            if not entered:
                self._counts["connect_failures"] += 1
            raise
        except asyncio.CancelledError:
            if not entered:
                _abandon_connect(client)
            raise

    async def _handle(self, client: aiomqtt.Client, message: aiomqtt.Message) -> None:
        if not message.topic.matches(self.topic):  # nothing else is subscribed
            _log.debug("commands: ignoring a message on %s", message.topic)
            return
        self._counts["received"] += 1
        payload = message.payload
        data = payload if isinstance(payload, bytes) else str(payload).encode("utf-8")
        try:
            command = parse_command(data)
        except CommandError as exc:
            if message.retain:
                self._counts["rejected"] += 1
                error = _RETAINED
            else:
                self._counts["malformed"] += 1
                error = str(exc)
            _log.warning("commands: refused a %s message (id %r): %s",
                         "retained" if message.retain else "malformed", exc.command_id, error)
            ack = ack_payload(exc.command_id, accepted=False, error=error)
        else:
            ack = self._admit(command, retained=message.retain)
        await self._ack(client, ack)

    def _admit(self, command: Command, *, retained: bool) -> dict[str, Any]:
        """Queue ``command`` or say why not; the acknowledgement to send."""
        if retained:
            return self._refuse(command, _RETAINED)
        if command.id in self._accepted_ids:
            self._counts["duplicates"] += 1
            self._accepted_ids.move_to_end(command.id)
            _log.info("commands: %s %r again: a duplicate, not queued twice", command.command,
                      command.id)
            return ack_payload(command.id, accepted=True, command=command.command,
                               duplicate=True)
        if self.check is not None:
            try:
                error = self.check(command)
            except Exception as exc:
                _log.exception("commands: the check of %s %r failed", command.command,
                               command.id)
                error = f"the vehicle could not check the command: {exc}"
            if error is not None:
                return self._refuse(command, str(error))
        try:
            self.commands.put_nowait(command)
        except asyncio.QueueFull:
            _log.error("commands: %s %r refused: the command queue is full (%d waiting)",
                       command.command, command.id, self.commands.qsize())
            self._counts["rejected"] += 1
            return ack_payload(
                command.id, accepted=False, command=command.command,
                error=f"command queue full: {self.commands.qsize()} commands are waiting; "
                "send it again later",
            )
        self._accepted_ids[command.id] = command.command
        while len(self._accepted_ids) > self.remember_ids:
            self._accepted_ids.popitem(last=False)
        self._counts["accepted"] += 1
        _log.info("commands: accepted %s %r%s", command.command, command.id,
                  "" if command.reason is None else f" ({command.reason})")
        return ack_payload(command.id, accepted=True, command=command.command)

    def _refuse(self, command: Command, error: str) -> dict[str, Any]:
        self._counts["rejected"] += 1
        _log.warning("commands: refused %s %r: %s", command.command, command.id, error)
        return ack_payload(command.id, accepted=False, error=error, command=command.command)

    async def _ack(self, client: aiomqtt.Client, ack: dict[str, Any]) -> None:
        try:
            await client.publish(self.ack_topic, encode_json(ack), qos=1, retain=False)
        except aiomqtt.MqttError:
            self._counts["ack_failures"] += 1
            _log.warning("commands: the acknowledgement of %r was not sent", ack["id"])
            raise
        self._counts["acks"] += 1


_RETAINED: Final = (
    "retained command refused: a command is acted on when it is sent, not replayed to every new "
    "subscriber (clear it by publishing an empty retained message)"
)


def _check_full_topic(topic: object) -> None:
    if (
        not isinstance(topic, str)
        or not topic
        or topic.startswith("/")
        or topic.endswith("/")
        or "//" in topic
        or any(c in topic for c in "+#\x00")
    ):
        raise ValueError(
            f"the command topic must be a topic name without '+' or '#', got {topic!r}"
        )


def _check_granted(granted: object, topic: str) -> None:
    """Raise :class:`_SubscriptionRefusedError` when the SUBACK refuses the subscription."""
    for code in cast("list[Any] | tuple[Any, ...]", granted):
        value = getattr(code, "value", code)  # a paho ReasonCode, or a bare QoS / 0x80
        if isinstance(value, int) and value >= 0x80:
            raise _SubscriptionRefusedError(
                f"the broker refused the subscription to {topic} ({code}); check the ACL"
            )
