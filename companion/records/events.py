"""The event log ``events.jsonl``: an append-only file of one JSON object per line.

:class:`EventLog` appends each line with one ``write`` and fsyncs it before returning, so a crash
loses nothing that was logged. After a failed append (a full disk may leave part of a line) the
next line starts on a fresh line, so the torn one stays isolated; :func:`read_events` skips it.
The writer is not locked: its owner serialises appends and ``close``.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
from pathlib import Path
from typing import Any

from companion.records.atomic import fsync_dir, write_all

__all__ = ["EventLog", "read_events"]


class EventLog:
    """The open event log at ``path`` (created if missing, its directory fsync'd).

    Opening and appending raise ``OSError``; the caller names the file in its own error.
    """

    def __init__(self, path: Path, *, mode: int) -> None:
        self.path = path
        self._fd: int | None = os.open(
            path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, mode
        )
        self._torn = False
        try:
            fsync_dir(path.parent)
        except OSError:
            self.close()
            raise

    @property
    def closed(self) -> bool:
        return self._fd is None

    def append(self, line: bytes) -> None:
        """Append ``line`` (ending in a newline) and fsync it; ``EBADF`` once closed."""
        fd = self._fd
        if fd is None:
            raise OSError(errno.EBADF, "the log is closed")
        if self._torn:
            line = b"\n" + line  # start after whatever a failed write left behind
        try:
            write_all(fd, line)
            os.fsync(fd)
        except OSError:
            self._torn = True
            raise
        self._torn = False

    def close(self) -> None:
        """Close the file (further appends raise ``EBADF``); closing twice is harmless."""
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)


def read_events(path: str | Path) -> list[dict[str, Any]]:
    """The events of an ``events.jsonl``, skipping lines that do not parse (torn by a full disk
    or a crash mid-line; the writer never leaves one in the middle of the log otherwise)."""
    events: list[dict[str, Any]] = []
    with Path(path).open("rb") as lines:
        for line in lines:
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
            except ValueError:
                continue
            if isinstance(obj, dict):
                events.append(obj)
    return events
