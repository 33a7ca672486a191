"""``--collectors`` / ``--exclude-collectors``: which collectors of a run a reader takes.

Any archive can be read in part: ``loco learn --archive runs/r --exclude-collectors evil`` trains on
every collector but ``evil``; ``--collectors c0 c1`` on those two only. A named collector the run does
not hold is an error (a typo must not silently select nothing).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pipeline.errors import UserError

__all__ = ["CollectorSelection"]


@dataclass(frozen=True)
class CollectorSelection:
    """Which collectors of the archive to read."""

    collectors: tuple[str, ...] = ()
    """Read only these collectors (default: all)."""
    exclude_collectors: tuple[str, ...] = ()
    """Leave these collectors out."""

    @property
    def everything(self) -> bool:
        return not self.collectors and not self.exclude_collectors

    def resolve(self, available: Sequence[str]) -> tuple[str, ...] | None:
        """The collector ids to read out of ``available`` (a run's :attr:`Run.collectors`); ``None``
        for all of them. Raises :class:`UserError` for a name the run does not hold, or when nothing
        is left."""
        if self.everything:
            return None
        have = set(available)
        unknown = sorted((set(self.collectors) | set(self.exclude_collectors)) - have)
        if unknown:
            raise UserError(f"no collector {unknown[0]!r} in this archive (it has {', '.join(sorted(have)) or 'none'})")
        chosen = set(self.collectors or have) - set(self.exclude_collectors)
        if not chosen:
            raise UserError("--collectors / --exclude-collectors leave no collector to read")
        return tuple(sorted(chosen))
