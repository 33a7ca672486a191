"""Helpers shared by every ``loco`` subcommand: tyro parsing and one-line errors."""

from __future__ import annotations

import faulthandler
import functools
import json
import signal
import sys
import threading
from collections.abc import Callable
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


def parse(config_type: type[T], argv: list[str], prog: str, description: str | None = None) -> T:
    """Parse ``argv`` into the frozen dataclass ``config_type``; field docstrings become ``--help``."""
    return tyro.cli(config_type, args=argv, prog=prog, description=description)


def entry_point(prog: str) -> Callable[[Callable[[list[str]], int]], Callable[[list[str]], int]]:
    """Decorate ``main(argv)`` so a :class:`UserError` or a missing file prints one line, exit 2."""

    def wrap(func: Callable[[list[str]], int]) -> Callable[[list[str]], int]:
        @functools.wraps(func)
        def run(argv: list[str]) -> int:
            try:
                return int(func(argv) or 0)
            except (UserError, FileNotFoundError) as err:
                print(f"{prog}: error: {err}", file=sys.stderr)
                return 2

        return run

    return wrap


def emit(record: dict) -> None:
    """Print one JSON line (a benchmark or service record) and flush."""
    print(json.dumps(record), flush=True)
