"""Helpers shared by every ``loco`` subcommand: tyro parsing, one-line errors, atomic outputs.

The one guard (:func:`guarded`, used by :func:`entry_point` and by the ``loco`` dispatcher) turns
every ordinary bad input into one stderr line and exit 2, without a traceback: a
:class:`~pipeline.errors.UserError`, an ``OSError`` (missing file, permission denied, not a
directory, is a directory, disk full, ...). A closed stdout (``loco info ... | head``) ends the
command quietly with exit 141 (128 + SIGPIPE, what a shell reports for a killed writer). tyro's
parse errors come out as one line naming the flag and what it expected (:func:`parse`), and
:func:`parse` rejects zero or negative counts and sizes (:data:`POSITIVE_FIELDS`) wherever they
appear in a config. Outputs are written under a temporary name and renamed into place when complete
(:func:`atomic_path`, :func:`atomic_dir`), so a failed command leaves nothing that looks finished.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import faulthandler
import functools
import io
import json
import os
import re
import shutil
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import tyro

from pipeline.errors import UserError

T = TypeVar("T")


def stop_on_signals() -> threading.Event:
    """An event that SIGINT and SIGTERM set (graceful stop of a long-running command); also makes
    ``kill -USR1 <pid>`` dump every thread's stack. Call from the main thread."""
    stop = threading.Event()

    def handler(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    return stop


def last_json_line(path: Path) -> dict[str, Any] | None:
    """The last line of the text file ``path`` that is a JSON object (a child's summary), or None."""
    try:
        lines = Path(path).read_text(errors="replace").strip().splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            value = json.loads(line)
        except ValueError:
            continue
        if isinstance(value, dict):
            return value
    return None


POSITIVE_FIELDS: frozenset[str] = frozenset({
    "envs", "num_envs", "episodes", "collectors", "batch", "batch_size", "transitions", "steps", "iterations",
    "chunk_size", "chunk_mb", "segment_mb", "segment_s", "queue_size", "write_queue", "cache_depth",
    "event_cache_depth", "episode_bucket_size", "episode_s", "flush_s", "manifest_s", "refresh_s", "seconds",
    "heartbeat_s", "recovery_period_s", "replay_after_s", "horizon", "samples", "rollout_horizon", "hidden",
    "eval_every", "max_payload_mb", "seq_window", "dreamer_steps", "publish_every_s", "poll_s",
    "follow_max_s", "max_transitions", "epochs",
})
"""Config fields that are counts, sizes or periods: wherever one appears in a ``loco`` config (nested
configs too), :func:`parse` refuses a value <= 0 (``None`` means "not set" and passes)."""


def _tyro_error_line(text: str) -> str:
    """The message of tyro's boxed parse error (title, first paragraph, the flag's metavar) as one line."""
    clean = [ln.strip().strip("│╭╮╰╯─ ").strip() for ln in text.splitlines()]
    title = ""
    body: list[str] = []
    expected = ""
    section = 0
    for raw, ln in zip(text.splitlines(), clean):
        if raw.lstrip().startswith("╭"):
            title = ln
            continue
        if set(raw.strip()) <= set("│─ ") and "─" in raw:  # a separator inside the box
            section += 1
            continue
        if not ln or ln.startswith("For full helptext") or ln.startswith("Argument helptext"):
            continue
        if section == 0:
            body.append(ln)
        elif section == 1 and not expected and ln.startswith("-"):
            expected = ln
    message = " ".join(body) or title or "could not parse the arguments"
    message = re.sub(r"\s+", " ", message)
    if expected and expected.split()[0] in message:
        message += f" (expected {expected})"
    return message


def parse(config_type: type[T], argv: list[str], prog: str, description: str | None = None) -> T:
    """Parse ``argv`` into the frozen dataclass ``config_type``; field docstrings become ``--help``.

    A parse error raises :class:`UserError` with one line (the flag and what it expected) instead of
    tyro's box; a count or size in :data:`POSITIVE_FIELDS` that is <= 0 raises :class:`UserError`.
    ``--help`` prints as usual and exits 0.
    """
    captured = io.StringIO()
    saved = sys.stderr
    sys.stderr = captured
    try:
        cfg = tyro.cli(config_type, args=argv, prog=prog, description=description)
    except SystemExit as exit_:
        sys.stderr = saved
        if exit_.code in (0, None):
            saved.write(captured.getvalue())
            raise
        raise UserError(_tyro_error_line(captured.getvalue())) from None
    finally:
        sys.stderr = saved
    check_positive(cfg)
    return cfg


def check_positive(cfg: Any, prefix: str = "") -> None:
    """Raise :class:`UserError` for a :data:`POSITIVE_FIELDS` field of ``cfg`` (or a nested dataclass)
    that is <= 0."""
    if not dataclasses.is_dataclass(cfg):
        return
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            check_positive(value, prefix)
        elif (f.name in POSITIVE_FIELDS and isinstance(value, int | float) and not isinstance(value, bool)
              and value <= 0):
            raise UserError(f"--{prefix}{f.name.replace('_', '-')} must be > 0, got {value}")


_OS_ERRORS = {
    errno.EACCES: "permission denied", errno.EPERM: "operation not permitted",
    errno.ENOENT: "no such file or directory",
    errno.ENOTDIR: "not a directory", errno.EISDIR: "is a directory", errno.ENOSPC: "no space left on device",
    errno.EROFS: "read-only file system", errno.EEXIST: "already exists", errno.EDQUOT: "disk quota exceeded",
}


def os_error_line(err: OSError) -> str:
    """One line for an ``OSError``: what failed and on which path(s)."""
    if err.errno is None:  # raised with a message of ours (e.g. FileNotFoundError("no archive at ..."))
        return " ".join(str(err).split()) or type(err).__name__
    what = _OS_ERRORS.get(err.errno) or err.strerror or str(err) or type(err).__name__
    paths = [p for p in (err.filename, err.filename2) if p is not None]
    return f"{what}: {' -> '.join(str(p) for p in paths)}" if paths else f"{what} ({err})"


def _quiet_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null so the interpreter's final flush stays quiet."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def guarded(prog: str, func: Callable[[list[str]], int], argv: list[str]) -> int:
    """Run ``func(argv)`` under the one guard (see the module docstring); its exit code."""
    try:
        return int(func(argv) or 0)
    except BrokenPipeError:
        _quiet_stdout()
        return 141
    except UserError as err:
        print(f"{prog}: error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    except OSError as err:
        if err.errno == errno.EPIPE:
            _quiet_stdout()
            return 141
        print(f"{prog}: error: {os_error_line(err)}", file=sys.stderr)
        return 2


def entry_point(prog: str) -> Callable[[Callable[[list[str]], int]], Callable[[list[str]], int]]:
    """Decorate ``main(argv)`` with :func:`guarded`: bad input prints one line, exit 2."""

    def wrap(func: Callable[[list[str]], int]) -> Callable[[list[str]], int]:
        @functools.wraps(func)
        def run(argv: list[str]) -> int:
            return guarded(prog, func, argv)

        return run

    return wrap


def writable_dir(path: Path | str) -> Path:
    """Check that directory ``path`` exists or can be created, and that files can be made in it,
    without creating anything; raises ``OSError`` (not a directory, read-only file system, permission
    denied) so a command fails before its work, not after, and leaves nothing behind."""
    path = Path(path)
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(probe))
    if os.statvfs(probe).f_flag & os.ST_RDONLY:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(probe))
    if not os.access(probe, os.W_OK | os.X_OK):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(probe))
    return path


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.partial")


@contextlib.contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """Yield a temporary file name next to ``path``; rename it to ``path`` when the block ends without
    an exception, remove it otherwise (a failed command leaves nothing that looks finished)."""
    path = Path(path)
    tmp = _tmp_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


@contextlib.contextmanager
def atomic_dir(path: Path | str, replace: bool = True) -> Iterator[Path]:
    """Yield a fresh temporary directory next to ``path``; on success it replaces ``path`` (an existing
    one is removed first when ``replace``), on failure it is removed."""
    path = Path(path)
    tmp = _tmp_name(path)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
        if path.is_dir() and replace:
            shutil.rmtree(path)
        elif path.exists() and replace:
            path.unlink()
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def emit(record: dict) -> None:
    """Print one JSON line (a benchmark or service record) and flush."""
    print(json.dumps(record), flush=True)
