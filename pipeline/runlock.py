"""One writer per run folder: an OS lock on ``RUN/.lock`` (``flock``), the way Kafka (``.lock``),
PostgreSQL (``postmaster.pid``) and LevelDB (``LOCK``) refuse a second writer.

Every command that writes a run's segments or its ``manifest.json`` (``loco record``, ``loco ingest``,
``loco recover`` writing into a run folder, ``loco reindex``) holds :class:`RunLock` while it writes.
The lock is the kernel's: it is released when the process exits, however it exits (a SIGKILLed
recorder leaves no stale lock; the next recorder takes it at once). The file stays behind and holds
the holder's ``{"pid", "host", "command", "since_unix"}`` (JSON), so a refused writer can name it.

A second writer gets :class:`RunLockedError` (a :class:`~pipeline.errors.UserError`: one stderr line,
exit 2) before it changes anything. A file system that does not support ``flock`` (some FUSE and
network mounts answer ``ENOLCK`` / ``EOPNOTSUPP``) is an error too, never a silent unlocked write.
Readers (``info``, ``learn``, ``export``, ``view``) take no lock.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import socket
import time
from pathlib import Path
from types import TracebackType

from pipeline.errors import UserError

__all__ = ["LOCK_NAME", "RunLock", "RunLockedError", "holder"]

LOCK_NAME = ".lock"
"""The lock file inside a run folder."""


class RunLockedError(UserError):
    """Another process holds the run folder's lock (its message names the holder)."""


def holder(run_dir: Path | str) -> dict[str, object] | None:
    """What the lock file says about its (last) holder, or None when there is none / it is unreadable."""
    try:
        data = json.loads((Path(run_dir) / LOCK_NAME).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return data if isinstance(data, dict) else None


def _describe(info: dict[str, object] | None) -> str:
    if not info:
        return "another process (the lock file names no holder)"
    return f"{info.get('command', '?')} (pid {info.get('pid', '?')} on {info.get('host', '?')})"


class RunLock:
    """Exclusive, non-blocking ``flock`` on ``run_dir/.lock``; a context manager.

    Args:
        run_dir: the run folder (created if missing, as the writer would).
        command: who takes it (``"loco record"``, ...), written into the file.

    Raises:
        RunLockedError: the lock is held by another process (or another open of this one).
        UserError: the folder cannot hold a lock file, or its file system does not support locks.
    """

    def __init__(self, run_dir: Path | str, command: str) -> None:
        self.path = Path(run_dir) / LOCK_NAME
        self.command = command
        self._fd: int | None = None

    def acquire(self) -> RunLock:
        """Take the lock (see the class); returns self."""
        if self._fd is not None:
            return self
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as err:
            raise UserError(f"cannot lock run folder {self.path.parent}: {err.strerror or err}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise RunLockedError(
                    f"run folder {self.path.parent} is being written by {_describe(holder(self.path.parent))}; "
                    f"one writer per run (lock {self.path})") from None
            raise UserError(f"cannot lock run folder {self.path.parent} ({err.strerror or err}): its file system "
                            "does not support flock; write the run on a local disk") from None
        info = {"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
                "since_unix": round(time.time(), 3)}
        try:  # the holder's name; a full disk must not cost the lock itself
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        except OSError:
            pass
        self._fd = fd
        return self

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Drop the lock (the file stays; the next holder overwrites it)."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.release()
