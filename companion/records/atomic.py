"""Atomic file replacement: a reader sees the old file or the new one, never half of either.

:func:`atomic_write` writes the data to a temporary file in the same directory (so that the
rename stays on one file system), flushes and fsyncs it, ``os.replace``s it over the target and
fsyncs the directory so that the rename itself survives a power cut. A failure at any step
removes the temporary file and leaves the old file as it was; the ``OSError`` propagates for the
caller to name the file in its own error.

Only ``os`` calls are used (``os.open``, ``os.write``, ``os.fsync``, ``os.replace``): the records'
fault tests inject full disks and failing renames through them.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
from pathlib import Path

__all__ = ["DEFAULT_MODE", "SpaceReserve", "atomic_write", "fsync_dir", "write_all"]

#: The mode of a new file before the umask, as ``open()`` gives it.
DEFAULT_MODE = 0o666


def write_all(fd: int, data: bytes) -> None:
    """Write every byte of ``data`` to ``fd`` (``os.write`` may write less than asked)."""
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        view = view[written:]


def fsync_dir(directory: Path) -> None:
    """Make a rename or a new file in ``directory`` durable (no-op where directories cannot be
    fsync'd)."""
    fd = os.open(directory, os.O_RDONLY | os.O_CLOEXEC)
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def _create_temporary(path: Path, mode: int) -> tuple[Path, int]:
    """A new hidden file beside ``path``, opened for writing; its name is unique to this call,
    so that threads or processes replacing the same file never write into each other's."""
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, mode)
        except FileExistsError:
            continue
        return tmp, fd


def atomic_write(path: str | Path, data: bytes, *, mode: int = DEFAULT_MODE) -> Path:
    """Replace ``path`` with ``data`` atomically: temporary file, fsync, ``os.replace``, fsync
    of the directory. ``mode`` is the new file's mode before the umask. Returns the path.

    Raises ``OSError`` (the temporary file removed, the old file untouched) when any step fails.
    """
    target = Path(path)
    tmp, fd = _create_temporary(target, mode)
    try:
        try:
            write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(target.parent)
    return target


class SpaceReserve:
    """A file of ``size`` zero bytes at ``path``, kept so that its room can be given back when
    the disk is full (to write one last file that matters). Made on creation if there is room
    (``held`` says whether it was)."""

    def __init__(self, path: Path, size: int, mode: int = DEFAULT_MODE) -> None:
        self.path = path
        try:
            atomic_write(path, bytes(size), mode=mode)
            self.held = True
        except OSError:
            self.held = False  # already too full: nothing held back

    def release(self) -> bool:
        """Delete the file; whether there was one to give back."""
        held, self.held = self.held, False
        if held:
            with contextlib.suppress(OSError):
                self.path.unlink()
        return held
