"""Helpers shared by every ``loco`` subcommand: tyro parsing and one-line errors."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import TypeVar

import tyro

from pipeline.errors import UserError

T = TypeVar("T")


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
