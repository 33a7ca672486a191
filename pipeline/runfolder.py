"""The one run folder every stage reads and writes, and the old flags kept as deprecated aliases.

Layout (``loco launch`` creates the folder; every later stage takes it as its first argument)::

    runs/<run_id>/              MCAP segments, manifest.json        loco launch / loco record
    runs/<run_id>/checkpoints/  <variant>/<version>/                loco learn
    runs/<run_id>/eval/         eval.json, CSV, PNG                 loco eval-dynamics
    runs/<run_id>/plan/         plan_<variant>_<preset>.json, .rrd  loco plan
    runs/<run_id>/report/       report.md, figures                  loco report
    runs/<run_id>/parquet/      partitioned Parquet / LeRobot       loco export

Explicit flags (``--checkpoints``, ``--out``, ...) still override each default.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

SUBDIRS: tuple[str, ...] = ("checkpoints", "eval", "plan", "report", "parquet")
"""Sub-folders of a run folder, one per stage."""


def run_dir(path: Path) -> Path:
    """The run folder of ``path``: itself if a directory, else the folder holding the file (a segment)."""
    p = Path(path)
    return p if p.is_dir() or not p.suffix else p.parent


def sub(path: Path, name: str) -> Path:
    """``<run folder of path>/<name>`` for ``name`` in :data:`SUBDIRS`."""
    if name not in SUBDIRS:
        raise ValueError(f"unknown run sub-folder {name!r}; one of {', '.join(SUBDIRS)}")
    return run_dir(path) / name


def rewrite_deprecated(
    argv: Sequence[str],
    prog: str,
    positional: Sequence[str] = (),
    renames: Mapping[str, str] | None = None,
) -> list[str]:
    """Turn deprecated flags into today's arguments, with one warning line each on stderr.

    Args:
        argv: the command's arguments.
        prog: ``loco <command>`` (for the messages).
        positional: old flags whose value is now the first positional argument (``--archive X``
            -> ``X``).
        renames: old flag -> new flag (``--root`` -> ``--checkpoints``).

    Returns:
        the rewritten argument list (a positional taken from a flag goes first).
    """
    renames = dict(renames or {})
    out: list[str] = []
    front: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        name, eq, value = arg.partition("=")
        if name in positional or name in renames:
            if not eq and name in positional:
                if i + 1 >= len(argv):
                    out.append(arg)  # let the parser report the missing value
                    i += 1
                    continue
                value = argv[i + 1]
                i += 1
            if name in positional:
                print(f"{prog}: warning: {name} is deprecated; pass the run folder first: `{prog} {value} ...`",
                      file=sys.stderr)
                front.append(value)
            else:
                print(f"{prog}: warning: {name} is deprecated; use {renames[name]}", file=sys.stderr)
                out.append(renames[name] + (f"={value}" if eq else ""))
            i += 1
            continue
        out.append(arg)
        i += 1
    return front + out


__all__ = ["SUBDIRS", "rewrite_deprecated", "run_dir", "sub"]
